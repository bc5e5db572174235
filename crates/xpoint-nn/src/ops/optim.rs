//! Adam with PyTorch's two weight-decay forms (L2 added to the gradient, as `torch.optim.Adam`,
//! or decoupled, as `AdamW`), and learning-rate schedules.

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};

use crate::{Error, Result};

/// Hyper-parameters of [`Adam`] (PyTorch defaults, no weight decay).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay β₁.
    pub beta1: f64,
    /// Second-moment decay β₂.
    pub beta2: f64,
    /// Denominator epsilon.
    pub eps: f64,
    /// Weight decay factor.
    pub weight_decay: f64,
    /// `true`: AdamW (`θ ← θ − lr·wd·θ`); `false`: L2 (`g ← g + wd·θ`, plain Adam).
    pub decoupled: bool,
}

impl Default for AdamConfig {
    fn default() -> Self {
        AdamConfig {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.0,
            decoupled: false,
        }
    }
}

/// Adam over a set of variables; variables without a gradient in a step are left untouched.
#[derive(Debug)]
pub struct Adam {
    vars: Vec<Var>,
    moments: Vec<(Tensor, Tensor)>,
    step: usize,
    cfg: AdamConfig,
}

impl Adam {
    /// An optimiser over `vars` (pass only trainable ones: see `is_buffer_name`).
    pub fn new(vars: Vec<Var>, cfg: AdamConfig) -> Result<Self> {
        if cfg.lr.is_nan()
            || cfg.lr < 0.0
            || !(0.0..1.0).contains(&cfg.beta1)
            || !(0.0..1.0).contains(&cfg.beta2)
        {
            return Err(Error::invalid(
                "adam",
                format!("{cfg:?}"),
                "need lr >= 0 and betas in [0, 1)",
            ));
        }
        let moments = vars
            .iter()
            .map(|v| Ok((v.zeros_like()?, v.zeros_like()?)))
            .collect::<Result<Vec<_>>>()?;
        Ok(Adam {
            vars,
            moments,
            step: 0,
            cfg,
        })
    }

    /// The current learning rate.
    pub fn lr(&self) -> f64 {
        self.cfg.lr
    }

    /// Sets the learning rate (for schedules).
    pub fn set_lr(&mut self, lr: f64) {
        self.cfg.lr = lr;
    }

    /// Steps taken so far.
    pub fn steps(&self) -> usize {
        self.step
    }

    /// One update from `grads`.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.step += 1;
        let c = self.cfg;
        let t = self.step as i32;
        let bc1 = 1.0 - c.beta1.powi(t);
        let bc2 = 1.0 - c.beta2.powi(t);
        for (var, (m, v)) in self.vars.iter().zip(self.moments.iter_mut()) {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            let theta = var.as_detached_tensor();
            let mut g = g.detach();
            let mut theta_next = theta.clone();
            if c.weight_decay != 0.0 {
                if c.decoupled {
                    theta_next = (theta_next * (1.0 - c.lr * c.weight_decay))?;
                } else {
                    g = (g + (&theta * c.weight_decay)?)?;
                }
            }
            *m = ((&*m * c.beta1)? + (&g * (1.0 - c.beta1))?)?;
            *v = ((&*v * c.beta2)? + (g.sqr()? * (1.0 - c.beta2))?)?;
            let denom = ((&*v / bc2)?.sqrt()? + c.eps)?;
            let update = ((&*m / bc1)? / denom)?;
            var.set(&(theta_next - (update * c.lr)?)?)?;
        }
        Ok(())
    }
}

// Optimiser state for checkpoints: exact resumption needs the moments and the step count.
impl Adam {
    /// The `(first, second)` moments of each variable, in the order given to [`Adam::new`].
    pub fn moments(&self) -> &[(Tensor, Tensor)] {
        &self.moments
    }

    /// Restores a saved step count and moments (same order and shapes as the variables).
    pub fn restore(&mut self, step: usize, moments: Vec<(Tensor, Tensor)>) -> Result<()> {
        let ok = moments.len() == self.vars.len()
            && moments
                .iter()
                .zip(&self.vars)
                .all(|((m, v), var)| m.dims() == var.dims() && v.dims() == var.dims());
        if !ok {
            return Err(Error::SizeMismatch {
                what: "adam state: moments do not match the variables".into(),
            });
        }
        self.step = step;
        self.moments = moments;
        Ok(())
    }
}

/// A learning-rate schedule: `lr(step)` from the base rate, after an optional linear warm-up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LrSchedule {
    /// The base rate throughout.
    Constant,
    /// Multiplies by `gamma` every `step_size` steps (PyTorch `StepLR`).
    Step {
        /// Steps between decays.
        step_size: usize,
        /// Decay factor.
        gamma: f64,
    },
    /// Cosine annealing from the base rate to `min_lr` over `total` steps.
    Cosine {
        /// Steps of the schedule.
        total: usize,
        /// Final rate.
        min_lr: f64,
    },
}

impl LrSchedule {
    /// The rate at `step` (0-based), with a linear warm-up over the first `warmup` steps.
    pub fn lr_at(&self, base: f64, step: usize, warmup: usize) -> f64 {
        if step < warmup {
            return base * (step + 1) as f64 / warmup as f64;
        }
        let s = step - warmup;
        match *self {
            LrSchedule::Constant => base,
            LrSchedule::Step { step_size, gamma } => {
                base * gamma.powi((s / step_size.max(1)) as i32)
            }
            LrSchedule::Cosine { total, min_lr } => {
                let t = (s as f64 / total.max(1) as f64).min(1.0);
                min_lr + 0.5 * (base - min_lr) * (1.0 + (std::f64::consts::PI * t).cos())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// Two steps of Adam with L2 decay on f(θ) = Σ θ², computed by hand.
    #[test]
    fn adam_l2_matches_hand_computation() {
        let dev = Device::Cpu;
        let var = Var::new(&[1.0f64, -2.0], &dev).unwrap();
        let cfg = AdamConfig {
            lr: 0.1,
            weight_decay: 0.5,
            ..Default::default()
        };
        let mut opt = Adam::new(vec![var.clone()], cfg).unwrap();
        let (mut m, mut v, mut th) = ([0.0f64; 2], [0.0f64; 2], [1.0f64, -2.0]);
        for t in 1..=2 {
            let loss = var.as_tensor().sqr().unwrap().sum_all().unwrap();
            opt.step(&loss.backward().unwrap()).unwrap();
            for i in 0..2 {
                let g = 2.0 * th[i] + 0.5 * th[i];
                m[i] = 0.9 * m[i] + 0.1 * g;
                v[i] = 0.999 * v[i] + 0.001 * g * g;
                let mh = m[i] / (1.0 - 0.9f64.powi(t));
                let vh = v[i] / (1.0 - 0.999f64.powi(t));
                th[i] -= 0.1 * mh / (vh.sqrt() + 1e-8);
            }
        }
        let got: Vec<f64> = var.as_tensor().to_vec1().unwrap();
        for i in 0..2 {
            assert!((got[i] - th[i]).abs() < 1e-12, "{got:?} vs {th:?}");
        }
    }

    #[test]
    fn adamw_decouples_decay() {
        let dev = Device::Cpu;
        let var = Var::new(&[1.0f64], &dev).unwrap();
        let cfg = AdamConfig {
            lr: 0.1,
            weight_decay: 0.5,
            decoupled: true,
            ..Default::default()
        };
        let mut opt = Adam::new(vec![var.clone()], cfg).unwrap();
        let loss = var.as_tensor().sum_all().unwrap();
        opt.step(&loss.backward().unwrap()).unwrap();
        // θ(1 − lr·wd) − lr·m̂/(√v̂ + eps) with m̂ = 1, v̂ = 1.
        let got = var.as_tensor().to_vec1::<f64>().unwrap()[0];
        assert!((got - (0.95 - 0.1 / (1.0 + 1e-8))).abs() < 1e-12);
    }

    #[test]
    fn schedules() {
        let s = LrSchedule::Step {
            step_size: 10,
            gamma: 0.5,
        };
        assert_eq!(s.lr_at(1.0, 25, 0), 0.25);
        assert_eq!(LrSchedule::Constant.lr_at(2.0, 0, 4), 0.5);
        let c = LrSchedule::Cosine {
            total: 100,
            min_lr: 0.0,
        };
        assert!((c.lr_at(1.0, 50, 0) - 0.5).abs() < 1e-12);
        assert!(c.lr_at(1.0, 1000, 0).abs() < 1e-12);
    }
}
