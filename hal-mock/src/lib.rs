//! # trajguide-hal-mock
//!
//! Will hold scripted mocks of every HAL trait of `trajguide-core` and the simulated world
//! (tracks, camera renderer, robot physics) that runs the real control loop headless.
//!
//! **Status: empty.** The HAL traits do not exist yet (they arrive with the closed-loop issue),
//! so this crate deliberately exports nothing rather than pretend.
#![deny(unsafe_code)]
#![warn(missing_docs)]
