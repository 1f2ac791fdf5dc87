//! `trajguide dataset synth|survey|dagger`: data for training, made in the simulator
//! ([`crate::synth`] makes demonstrations and surveys; DAgger is [`dagger`]).

use anyhow::Result;

pub mod dagger;

use crate::synth::{self, SurveyOptions, SynthOptions};

/// What `trajguide dataset` does.
#[derive(clap::Subcommand, Clone, Debug)]
pub enum DatasetCommand {
    /// The expert drives generated tracks in varied conditions (light, camera tilt and height,
    /// frame rate, clutter, occlusion); every frame is preprocessed as on the robot and
    /// written with the expert's unit-length (linear, angular) command. Uses all cores.
    Synth(SynthOptions),
    /// Renders survey images with ground-truth line masks (white = line) for threshold
    /// training. Each image varies the floor, light, vignetting, noise and camera mount;
    /// every tenth has no tape in view (black mask).
    Survey(SurveyOptions),
    /// On-policy data (DAgger): per round, drive the model on gentle, hard, figure-eight and
    /// S-curve tracks in randomised worlds (0.3-1.2 m/s, 6-30 fps), label every frame it saw
    /// with the ideal expert, add the rows to the demonstrations, retrain from scratch and
    /// convert; each round is scored on a small hard suite (unseen seeds).
    Dagger(dagger::DaggerOptions),
}

/// Runs a `dataset` subcommand.
pub fn run(c: &DatasetCommand) -> Result<String> {
    match c {
        DatasetCommand::Synth(o) => synth::synth(o),
        DatasetCommand::Survey(o) => synth::survey(o),
        DatasetCommand::Dagger(o) => dagger::run(o),
    }
}
