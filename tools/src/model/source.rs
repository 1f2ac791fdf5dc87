//! A sequential model in Keras terms, before conversion.

use trajguide_core::nn::Activation;

/// One Keras layer with its weights (Keras layouts).
#[derive(Clone, Debug, PartialEq)]
pub enum SourceLayer {
    /// Dense on the last axis: kernel `[inputs][outputs]`.
    Dense {
        /// Layer name.
        name: String,
        /// Inputs.
        inputs: usize,
        /// Outputs.
        outputs: usize,
        /// Kernel, row-major `[inputs][outputs]`.
        kernel: Vec<f32>,
        /// Bias `[outputs]`.
        bias: Vec<f32>,
        /// Activation.
        activation: Activation,
    },
    /// Conv1D, valid padding, stride 1: kernel `[size][in_channels][filters]`.
    Conv1d {
        /// Layer name.
        name: String,
        /// Kernel size.
        size: usize,
        /// Input channels.
        channels: usize,
        /// Filters.
        filters: usize,
        /// Kernel.
        kernel: Vec<f32>,
        /// Bias `[filters]`.
        bias: Vec<f32>,
        /// Activation.
        activation: Activation,
        /// `channels_first` (input (channels, steps)) or channels-last (input (steps, channels)).
        channels_first: bool,
    },
    /// MaxPooling1D over axis 0 of the (rows, cols) activation, stride = pool.
    MaxPool {
        /// Pool size.
        pool: usize,
    },
    /// BatchNormalization over the last axis (inference form).
    BatchNorm {
        /// Layer name.
        name: String,
        /// Scale.
        gamma: Vec<f32>,
        /// Offset.
        beta: Vec<f32>,
        /// Moving mean.
        mean: Vec<f32>,
        /// Moving variance.
        variance: Vec<f32>,
        /// Epsilon.
        epsilon: f32,
    },
    /// Dropout (identity at inference).
    Dropout {
        /// Rate.
        rate: f32,
    },
    /// Reshape to (rows, cols).
    Reshape {
        /// Target shape.
        shape: (usize, usize),
    },
    /// (R, C) → (R * C).
    Flatten,
}

impl SourceLayer {
    /// Parameters as Keras counts them (BatchNorm counts its moving statistics).
    pub fn keras_parameters(&self) -> usize {
        match self {
            SourceLayer::Dense { kernel, bias, .. } | SourceLayer::Conv1d { kernel, bias, .. } => {
                kernel.len() + bias.len()
            }
            SourceLayer::BatchNorm { gamma, .. } => 4 * gamma.len(),
            _ => 0,
        }
    }

    /// A short description for the layer table.
    pub fn describe(&self) -> String {
        let act = |a: &Activation| format!("{a:?}").to_lowercase();
        match self {
            SourceLayer::Dense {
                name,
                outputs,
                activation,
                ..
            } => {
                format!("{name}: Dense {outputs}, {}", act(activation))
            }
            SourceLayer::Conv1d {
                name,
                size,
                filters,
                activation,
                channels_first,
                ..
            } => format!(
                "{name}: Conv1D {filters} x {size}, {}, {}",
                act(activation),
                if *channels_first {
                    "channels_first"
                } else {
                    "channels_last"
                }
            ),
            SourceLayer::MaxPool { pool } => format!("MaxPooling1D {pool}"),
            SourceLayer::BatchNorm { name, .. } => format!("{name}: BatchNormalization"),
            SourceLayer::Dropout { rate } => format!("Dropout {rate}"),
            SourceLayer::Reshape { shape } => format!("Reshape {shape:?}"),
            SourceLayer::Flatten => "Flatten".into(),
        }
    }
}

/// A whole source model.
#[derive(Clone, Debug, PartialEq)]
pub struct SourceModel {
    /// Input values (1024 for a 32x32 grid).
    pub inputs: usize,
    /// Layers in order.
    pub layers: Vec<SourceLayer>,
}

impl SourceModel {
    /// Total parameters as Keras counts them.
    pub fn keras_parameters(&self) -> usize {
        self.layers.iter().map(SourceLayer::keras_parameters).sum()
    }

    /// The layer table: one line per layer with its Keras parameter count, and the total.
    pub fn table(&self) -> String {
        let mut s = String::new();
        for l in &self.layers {
            s.push_str(&format!(
                "  {:<52} {:>9}\n",
                l.describe(),
                l.keras_parameters()
            ));
        }
        s.push_str(&format!(
            "  {:<52} {:>9}\n",
            "total (Keras count)",
            self.keras_parameters()
        ));
        s
    }
}
