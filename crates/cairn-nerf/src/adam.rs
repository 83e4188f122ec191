//! Adam with exponential learning-rate decay, on one flat parameter vector.
//!
//! The optimiser's state lives here, apart from the parameters and from the kernels that produce the
//! gradients, so any field (vanilla MLP, hash grid) trains with it.

use serde::{Deserialize, Serialize};

/// Adam's settings. The decay is `lr(step) = lr · decay_rate^(step / decay_steps)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct AdamConfig {
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    pub decay_rate: f32,
    pub decay_steps: u64,
}

impl Default for AdamConfig {
    /// The NeRF paper's: 5e-4 decaying to 5e-5 over 250k steps (its `lrate_decay` of 250 thousand),
    /// `eps = 1e-7` like its TensorFlow Adam.
    fn default() -> Self {
        Self {
            lr: 5e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-7,
            decay_rate: 0.1,
            decay_steps: 250_000,
        }
    }
}

impl AdamConfig {
    pub fn lr_at(&self, step: u64) -> f32 {
        self.lr
            * self
                .decay_rate
                .powf(step as f32 / self.decay_steps.max(1) as f32)
    }
}

/// First and second moments and the step count.
#[derive(Clone, Debug, PartialEq)]
pub struct AdamState {
    pub m: Vec<f32>,
    pub v: Vec<f32>,
    pub step: u64,
}

impl AdamState {
    pub fn new(num_params: usize) -> Self {
        Self {
            m: vec![0.0; num_params],
            v: vec![0.0; num_params],
            step: 0,
        }
    }

    /// One update of `params` from `grad_scale · grads`.
    pub fn update(&mut self, cfg: &AdamConfig, params: &mut [f32], grads: &[f32], grad_scale: f32) {
        let lr = cfg.lr_at(self.step);
        self.step += 1;
        let t = self.step as i32;
        let bc1 = 1.0 - cfg.beta1.powi(t);
        let bc2 = 1.0 - cfg.beta2.powi(t);
        // Fold the bias corrections into the step size: lr·√bc2/bc1, eps scaled to match.
        let alpha = lr * bc2.sqrt() / bc1;
        let eps = cfg.eps * bc2.sqrt();
        let (b1, b2) = (cfg.beta1, cfg.beta2);
        for (((p, g), m), v) in params
            .iter_mut()
            .zip(grads)
            .zip(self.m.iter_mut())
            .zip(self.v.iter_mut())
        {
            let g = g * grad_scale;
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            *p -= alpha * *m / (v.sqrt() + eps);
        }
    }
}
