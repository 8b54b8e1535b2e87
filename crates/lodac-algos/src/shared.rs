//! The building blocks every algorithm uses (DESIGN.md section 11): the device batch of transitions,
//! the learned log-scalar (SAC's temperature, LODAC's temperature and CQL Lagrange multiplier,
//! COMBO's temperature), reading one-element tensors, and the [`MetricSink`] training loops report to. The host-side replay buffer is
//! [`lodac_data::ReplayBuffer`]. What two algorithms share belongs here (or in
//! [`crate::distributional`] and [`crate::twin_q`]) rather than in either of them.

use lodac_data::HostBatch;
use lodac_nn::burn;
use lodac_nn::burn::module::Param;
use lodac_nn::{Device, Module, Tensor, TensorData};

/// A training metric beyond this magnitude is a divergence even while it is finite. Sane runs stay
/// far below it (the walker world model's loss is about 1.1e4, an agent's values are at most about
/// `r_max / (1 - gamma)`, a few hundred), and a run that went bad shows far above it before it
/// overflows: a world model resumed at a learning rate of 1 logged a loss of 6.8e34 one update later
/// and trained on, finite, at 4.7e34; LODAC at rates of 1 reached a critic loss of 1e19 and a
/// temperature of 5e16 (docs/reliability.md). Caught there, the error names a checkpoint from before
/// the damage.
pub const DIVERGENCE_BOUND: f64 = 1e12;

/// Whether a metric says the run diverged: not finite, or beyond [`DIVERGENCE_BOUND`].
pub fn diverged(value: f64) -> bool {
    !value.is_finite() || value.abs() > DIVERGENCE_BOUND
}

/// A learned positive scalar `exp(log_alpha)`: a temperature or a Lagrange multiplier, learned in
/// log space so that it stays positive. Parameter `log_alpha` `[1]` (the name the checkpoints
/// store, for every use).
#[derive(Module, Debug)]
pub struct LogScalar {
    /// `ln` of the value.
    pub log_alpha: Param<Tensor<1>>,
}

impl LogScalar {
    /// A scalar starting at `value` (> 0).
    pub fn new(value: f64, device: &Device) -> Self {
        Self {
            log_alpha: Param::from_tensor(Tensor::from_floats([value.ln() as f32], device)),
        }
    }

    /// `exp(log_alpha)`, detached.
    ///
    /// Detached *before* the `exp`: an `exp` of the tracked parameter would register a node in the
    /// parameter's autodiff graph that no backward ever consumes. burn-autodiff 0.22.1 keeps such nodes
    /// for as long as the parameter lives, and every later `backward` sweeps them all
    /// (`GraphCleaner::cleanup_orphaned_entries`, whose cost grows with their number squared): with
    /// two or three calls per update the LODAC update slowed from 124 to 307 ms within 1500 updates
    /// (debug shapes; docs/performance.md, session 14). The value is the same.
    ///
    /// # Shapes
    /// - returns: `[1]`
    pub fn alpha(&self) -> Tensor<1> {
        self.log_alpha.val().detach().exp()
    }
}

/// A batch of transitions on the device.
#[derive(Clone, Debug)]
pub struct Batch {
    /// `[batch, obs_dim]`.
    pub obs: Tensor<2>,
    /// `[batch, |A|]`.
    pub actions: Tensor<2>,
    /// `[batch, 1]`.
    pub rewards: Tensor<2>,
    /// `[batch, obs_dim]`.
    pub next_obs: Tensor<2>,
    /// `[batch, 1]`: `1 - terminal` (1 after a truncation: bootstrap).
    pub not_done: Tensor<2>,
}

impl Batch {
    /// Upload a host batch.
    pub fn from_host(b: &HostBatch, obs_dim: usize, action_dim: usize, device: &Device) -> Self {
        let n = b.rewards.len();
        let t = |data: &[f32], cols: usize| {
            Tensor::<2>::from_data(TensorData::new(data.to_vec(), [n, cols]), device)
        };
        let not_done: Vec<f32> = b.terminals.iter().map(|t| 1.0 - t).collect();
        Self {
            obs: t(&b.obs, obs_dim),
            actions: t(&b.actions, action_dim),
            rewards: t(&b.rewards, 1),
            next_obs: t(&b.next_obs, obs_dim),
            not_done: t(&not_done, 1),
        }
    }

    /// Rows.
    pub fn len(&self) -> usize {
        self.obs.dims()[0]
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Read a one-element tensor.
pub fn scalar(t: &Tensor<1>) -> f32 {
    t.clone().into_scalar::<f32>()
}

/// The mean over the twin critics of one quantity read back per critic: `(q1 + q2) / 2` in f32.
///
/// Every algorithm logs one `critic_loss` and one `q_mean` (docs/metrics.md), whether its critics'
/// values arrive as one stacked tensor or one scalar per critic; those read per critic are merged
/// here, on the host, so that each tag is the same f32 expression of the same host values in every
/// algorithm (and in the PyTorch peers, `bench/peer/common.py::twin_mean`).
pub fn twin_mean(q1: f32, q2: f32) -> f32 {
    (q1 + q2) / 2.0
}

/// The return quantiles of both critics of `critic` at `M` actions per row and fractions shared by
/// all rows (LODAC's and LODAC-O's `quantiles`, for tests and diagnostics).
///
/// # Shapes
/// - `feat`: `[B, F]`; `actions`: `[B, M, A]` row-major; `taus`: `[N]`; returns `[2, B, M, N]`
///   row-major
///
/// # Panics
/// If `actions` is not `[B, M, action_dim]`.
pub(crate) fn critic_quantiles(
    critic: &lodac_nn::IqnCritic,
    feat: Tensor<2>,
    actions: &[f32],
    action_dim: usize,
    taus: &[f32],
) -> Vec<f32> {
    let device = feat.device();
    let n = feat.dims()[0];
    let m = actions.len() / (n * action_dim).max(1);
    assert_eq!(
        actions.len(),
        n * m * action_dim,
        "{} action floats is not [{n}, M, {action_dim}]",
        actions.len(),
    );
    let a = Tensor::<3>::from_data(
        TensorData::new(actions.to_vec(), [n, m, action_dim]),
        &device,
    );
    let t = Tensor::<2>::from_data(TensorData::new(taus.to_vec(), [1, taus.len()]), &device);
    lodac_nn::HostTensor::from_tensor(critic.forward(feat, a, t)).data
}

/// A sample `tanh(mean + std * noise)` of a tanh-Gaussian policy, the noise drawn from `rng`
/// (LODAC's and COMBO's exploration actions).
///
/// # Shapes
/// - `feat`: `[N, F]`; returns `[N, A]`
pub(crate) fn sample_tanh_gaussian(
    actor: &lodac_nn::TanhGaussianActor,
    feat: Tensor<2>,
    rng: &mut rand::rngs::ChaCha8Rng,
) -> Tensor<2> {
    let noise = lodac_nn::normal_tensor(rng, feat.dims()[0], actor.action_dim, &feat.device());
    actor.sample(feat, noise).0
}

/// `Err` naming `key` unless `hidden` is a non-empty list of positive widths.
pub(crate) fn check_hidden(key: &str, hidden: &[usize]) -> Result<(), String> {
    if hidden.is_empty() || hidden.contains(&0) {
        return Err(format!(
            "{key} = {hidden:?}: give at least one layer, each of width >= 1"
        ));
    }
    Ok(())
}

/// `Err` naming the first of `sizes` (`(key, value)`) that is 0.
pub(crate) fn check_positive(sizes: &[(&str, usize)]) -> Result<(), String> {
    match sizes.iter().find(|(_, v)| *v == 0) {
        Some((name, _)) => Err(format!("{name} = 0: must be >= 1")),
        None => Ok(()),
    }
}

/// `Err` naming `key` unless `lo <= value <= hi` (and `value` is finite); `lo_open` excludes `lo`.
pub(crate) fn check_range(
    key: &str,
    value: f64,
    lo: f64,
    hi: f64,
    lo_open: bool,
) -> Result<(), String> {
    let above = if lo_open { value > lo } else { value >= lo };
    if !(value.is_finite() && above && value <= hi) {
        let open = if lo_open { "(" } else { "[" };
        return Err(format!("{key} = {value} must be in {open}{lo}, {hi}]"));
    }
    Ok(())
}

/// Where a training loop's metrics go: `lodac_log::Metrics` behind the binary's progress bar, a vector
/// in tests. SAC's behaviour training and the offline agents' Algorithm 1 both report through it.
pub trait MetricSink {
    /// Log one scalar.
    fn scalar(&mut self, tag: &str, step: u64, value: f64) -> anyhow::Result<()>;
    /// Flush (called after each evaluation, before the checkpoint is written).
    fn flush(&mut self) -> anyhow::Result<()> {
        Ok(())
    }
    /// Progress report: called after every step, with a message after each evaluation.
    fn progress(&mut self, _step: u64, _message: Option<&str>) {}
    /// A resumed run continues from `step` (called once, before its first update): rates and ETAs
    /// should count from there.
    fn resumed_at(&mut self, _step: u64) {}
}

/// Collects `(tag, step, value)` (tests, quick looks).
impl MetricSink for Vec<(String, u64, f64)> {
    fn scalar(&mut self, tag: &str, step: u64, value: f64) -> anyhow::Result<()> {
        self.push((tag.to_string(), step, value));
        Ok(())
    }
}

/// A copy of `module` whose parameters record no autodiff graph: for acting (rollouts, evaluation)
/// and for the forward passes of an update whose outputs are detached (target actions, CQL actions).
///
/// Running those on the tracked parameters left their forward graphs in burn-autodiff 0.22.1's
/// registry (nothing runs their backward), and every later `backward` swept all of them
/// (`GraphCleaner::cleanup_orphaned_entries`): on walker the LODAC update went from 0.5 s to 2 s
/// after its first rollouts, 45% of it in that sweep (docs/performance.md, session 13). The
/// parameters are forced first, because `no_grad` on a not-yet-initialised clone would switch off the
/// original's gradients too ([`lodac_nn::init_params`]). The values are the same, so are the results.
pub(crate) fn untracked<M: lodac_nn::Module>(module: &M) -> M {
    lodac_nn::init_params(module.clone()).no_grad()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_metric_diverged_when_it_is_not_finite_or_beyond_the_bound_either_side() {
        for v in [
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            1.0000001e12,
            -1.6e12,
            6.8e34,
        ] {
            assert!(diverged(v), "{v}");
        }
        // The sane range: the walker world model's loss, a Q value, a capped CQL multiplier.
        for v in [0.0, -11299.7, 230.0, 1e6, 1e12, -1e12] {
            assert!(!diverged(v), "{v}");
        }
    }
}
