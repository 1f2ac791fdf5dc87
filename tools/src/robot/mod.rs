//! What `drive` and `record` share on the robot: the motor controller ([`motor`]), the
//! `robot.json` settings ([`settings`]), Ctrl-C ([`interrupt`]), and keyboard
//! teleoperation for `record` ([`teleop`]).

pub mod interrupt;
pub mod motor;
pub mod settings;
pub mod teleop;
