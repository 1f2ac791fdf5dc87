//! What `drive` and `record` share on the robot: the motor controller ([`motor`]), the
//! `robot.json` settings ([`settings`]), and Ctrl-C ([`interrupt`]).

pub mod interrupt;
pub mod motor;
pub mod settings;
