//! Adam with exponential learning-rate decay, on one flat parameter vector.
//!
//! The optimiser's state lives here, apart from the parameters and from the kernels that produce the
//! gradients, so any field (vanilla MLP, hash grid) trains with it.

use rayon::prelude::*;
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

    /// One update of `params` from `grad_scale · Σ grads` (the workers' gradients, summed here), which
    /// it leaves zeroed for the next step: one pass over the memory instead of three.
    pub fn update(
        &mut self,
        cfg: &AdamConfig,
        params: &mut [f32],
        grads: &mut [&mut [f32]],
        grad_scale: f32,
    ) {
        let lr = cfg.lr_at(self.step);
        self.step += 1;
        let t = self.step as i32;
        let bc1 = 1.0 - cfg.beta1.powi(t);
        let bc2 = 1.0 - cfg.beta2.powi(t);
        // Fold the bias corrections into the step size: lr·√bc2/bc1, eps scaled to match.
        let alpha = lr * bc2.sqrt() / bc1;
        let eps = cfg.eps * bc2.sqrt();
        let (b1, b2) = (cfg.beta1, cfg.beta2);
        // Blocks of 16 k parameters, shared among the cores (a hash grid has tens of millions).
        const BLOCK: usize = 1 << 14;
        let n = params.len();
        let blocks = n.div_ceil(BLOCK);
        // Each block's slices of every gradient, so that the blocks can go to different threads.
        let mut per_block: Vec<Vec<&mut [f32]>> = (0..blocks).map(|_| Vec::new()).collect();
        for g in grads.iter_mut() {
            for (b, chunk) in g[..n].chunks_mut(BLOCK).enumerate() {
                per_block[b].push(chunk);
            }
        }
        params
            .par_chunks_mut(BLOCK)
            .zip(self.m.par_chunks_mut(BLOCK))
            .zip(self.v.par_chunks_mut(BLOCK))
            .zip(per_block.par_iter_mut())
            .for_each(|(((p, m), v), gs)| {
                let Some((sum, rest)) = gs.split_first_mut() else {
                    return;
                };
                // The block stays in cache between the two passes; both vectorise.
                for other in rest.iter_mut() {
                    for (a, b) in sum.iter_mut().zip(other.iter_mut()) {
                        *a += *b;
                        *b = 0.0;
                    }
                }
                for (((p, m), v), g) in p.iter_mut().zip(m).zip(v).zip(sum.iter_mut()) {
                    let gs = *g * grad_scale;
                    *g = 0.0;
                    *m = b1 * *m + (1.0 - b1) * gs;
                    *v = b2 * *v + (1.0 - b2) * gs * gs;
                    *p -= alpha * *m / (v.sqrt() + eps);
                }
            });
    }
}
