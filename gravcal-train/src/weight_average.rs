//! A running average of the trained weights (heads and, when fine-tuning, the backbone tail),
//! updated after every optimizer step: exponential (`gravcal-train --ema DECAY`) or uniform
//! from the start of an epoch on (`gravcal-train --swa-from EPOCH`: stochastic weight
//! averaging, dense as in SWAD, Cha et al. 2021, which found such averages generalize better to
//! unseen domains — here, unseen scenes).
//!
//! With `--ema` the per-epoch validation, the best-epoch choice and the exported model use the
//! averaged weights; training itself goes on from the raw ones. The decay is warmed up as
//! `min(decay, (1 + t) / (10 + t))` after `t` updates, so that the first epoch's average is not
//! dominated by the initial weights. The warm-up stays below a cap `d` for the first
//! `(10d − 1) / (1 − d)` updates (4 490 for 0.998): until then the average weighs update `s` by
//! about `((s + 10) / (t + 10))^9`, an average over roughly the last tenth of the updates.
//! The uniform average weighs its starting weights and every update since equally: decay
//! `(1 + t) / (2 + t)` after `t` updates.

use gravcal_host::backbone::finetuned_tail::BackboneTail;
use gravcal_host::heads_blob::HeadsWeights;

/// How the running average weighs the steps.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Schedule {
    /// Exponential with this (warmed-up) decay.
    Exponential(f64),
    /// Every step since the start equally.
    Uniform,
}

/// The running average.
#[derive(Clone, Debug)]
pub struct WeightAverage {
    schedule: Schedule,
    updates: u64,
    heads: HeadsWeights,
    tail: Option<BackboneTail>,
}

fn lerp(avg: &mut [f32], x: &[f32], a: f32) {
    for (m, &v) in avg.iter_mut().zip(x) {
        *m += a * (v - *m);
    }
}

impl WeightAverage {
    /// An exponential average starting at these weights. `decay` in `(0, 1)`.
    pub fn new(decay: f64, heads: &HeadsWeights, tail: Option<&BackboneTail>) -> Self {
        Self::start(Schedule::Exponential(decay), heads, tail)
    }

    /// A uniform average of these weights and of every update from now on.
    pub fn uniform(heads: &HeadsWeights, tail: Option<&BackboneTail>) -> Self {
        Self::start(Schedule::Uniform, heads, tail)
    }

    fn start(schedule: Schedule, heads: &HeadsWeights, tail: Option<&BackboneTail>) -> Self {
        WeightAverage {
            schedule,
            updates: 0,
            heads: heads.clone(),
            tail: tail.cloned(),
        }
    }

    /// The decay used by the next update.
    pub fn current_decay(&self) -> f64 {
        let t = self.updates as f64;
        match self.schedule {
            Schedule::Exponential(d) => d.min((1.0 + t) / (10.0 + t)),
            Schedule::Uniform => (1.0 + t) / (2.0 + t),
        }
    }

    /// Updates so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// One update toward the weights after an optimizer step. The shapes must be those the
    /// average started from (the trainer's own model).
    pub fn update(&mut self, heads: &HeadsWeights, tail: Option<&BackboneTail>) {
        let a = (1.0 - self.current_decay()) as f32;
        for (m, x) in self.heads.weights.iter_mut().zip(&heads.weights) {
            lerp(m, x, a);
        }
        for (m, x) in self.heads.bias.iter_mut().zip(&heads.bias) {
            lerp(m, x, a);
        }
        if let (Some(m), Some(x)) = (self.tail.as_mut(), tail) {
            for (cm, cx) in m.convs_mut().into_iter().zip(x.convs()) {
                lerp(&mut cm.weight, &cx.weight, a);
                lerp(&mut cm.bias, &cx.bias, a);
            }
        }
        self.updates += 1;
    }

    /// The averaged heads.
    pub fn heads(&self) -> &HeadsWeights {
        &self.heads
    }

    /// The averaged tail, when fine-tuning.
    pub fn tail(&self) -> Option<&BackboneTail> {
        self.tail.as_ref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gravcal_nostd::blob::Dims;

    fn heads(v: f32) -> HeadsWeights {
        let dims = Dims {
            features: 2,
            prior_hidden: 1,
            corr_hidden: 1,
            img_hidden: 1,
        };
        HeadsWeights {
            dims,
            weights: std::array::from_fn(|_| vec![v; 2]),
            bias: std::array::from_fn(|_| vec![v; 1]),
        }
    }

    #[test]
    fn warm_up_then_exponential_average() {
        let mut avg = WeightAverage::new(0.9, &heads(0.0), None);
        // First update: decay (1 + 0) / 10 = 0.1, so the average moves 90 % of the way.
        avg.update(&heads(1.0), None);
        assert!((avg.heads().weights[0][0] - 0.9).abs() < 1e-6);
        // After the warm-up the decay is capped at 0.9.
        for _ in 0..200 {
            avg.update(&heads(1.0), None);
        }
        assert!((avg.current_decay() - 0.9).abs() < 1e-12);
        avg.update(&heads(11.0), None);
        let w = avg.heads().weights[5][1];
        assert!((w - 2.0).abs() < 1e-4, "{w}");
        assert!((avg.heads().bias[3][0] - 2.0).abs() < 1e-4);
    }

    #[test]
    fn uniform_average_weighs_every_step_equally() {
        let mut avg = WeightAverage::uniform(&heads(0.0), None);
        for v in 1..=9 {
            avg.update(&heads(v as f32), None);
        }
        // (0 + 1 + ... + 9) / 10
        assert_eq!(avg.updates(), 9);
        for w in avg.heads().weights.iter().chain(&avg.heads().bias) {
            for &x in w {
                assert!((x - 4.5).abs() < 1e-5, "{x}");
            }
        }
        assert!((avg.current_decay() - 10.0 / 11.0).abs() < 1e-12);
    }
}
