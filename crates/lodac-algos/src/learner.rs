//! [`Learner`]: the one [`LatentAgent`] every offline algorithm shares.
//!
//! An algorithm implements [`Algorithm`]: its networks, its optimizers, its batch sizes, one update and
//! how it acts. That is all a reader of `lodac/`, `lompo/`, `combo/` or `lodac_o/` has to read. The
//! learner owns everything else, once: validation at construction, rows to tensors, the random
//! streams, the update count, and the checkpoint (the whole network module under `agent.`, every
//! optimizer by name under `agent.optim.`, the [`AgentState`] blob).

use lodac_core::SeedTree;
use lodac_data::HostBatch;
use lodac_nn::{
    Adam, CheckpointError, CheckpointReader, CheckpointWriter, Device, HostTensor, Module, Tensor,
    TensorData, seeded,
};
use rand::rngs::ChaCha8Rng;

use crate::agent::{AgentState, LatentAgent, Metric};
use crate::shared::{Batch, untracked};

/// Checkpoint prefix of every agent's modules (`agent.<field path>`) and optimizers
/// (`agent.optim.<name>`).
const PREFIX: &str = "agent";

/// What makes an offline algorithm itself. The value holds its settings (the config and whatever is
/// derived from it once, such as a target entropy).
pub trait Algorithm: Sized {
    /// The name in `--algo` and in the checkpoint's [`AgentState`].
    const NAME: &'static str;
    /// Whether exploration actions draw from a stream of their own, `seeds.child("act")` (LOMPO,
    /// COMBO), or from the update stream (LODAC, LODAC-O). Both streams are checkpointed.
    const OWN_ACT_STREAM: bool;
    /// Its settings.
    type Config: Clone;
    /// Every network and learned scalar, checkpointed as `agent.<field path>`.
    type Nets: Module + Clone;
    /// Its optimizers, checkpointed by name.
    type Optimizers: Optimizers;

    /// Check `config` for actions of `action_dim` dimensions and derive what the updates need.
    ///
    /// # Errors
    /// A message naming the bad setting.
    fn new(config: &Self::Config, action_dim: usize) -> Result<Self, String>;

    /// The settings.
    fn config(&self) -> &Self::Config;

    /// Fresh networks (called inside [`seeded`], so their draws are a function of the seed).
    fn nets(&self, feat_dim: usize, action_dim: usize, device: &Device) -> Self::Nets;

    /// Fresh optimizers.
    fn optimizers(&self) -> Self::Optimizers;

    /// Rows per update from `B_latent` and from `B_synthetic`.
    fn batch_sizes(&self) -> (usize, usize);

    /// One update: every step the algorithm schedules for `step.index`. Returns every logged scalar.
    fn update(
        &self,
        nets: &mut Self::Nets,
        opt: &mut Self::Optimizers,
        step: &UpdateInput,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Metric>;

    /// Exploration actions for the model rollouts (Alg. 1 lines 23-31).
    ///
    /// # Shapes
    /// - `feat`: `[N, F]`; returns `[N, A]`
    fn act(&self, nets: &Self::Nets, feat: Tensor<2>, rng: &mut ChaCha8Rng) -> Tensor<2>;

    /// The deterministic evaluation action.
    ///
    /// # Shapes
    /// - `feat`: `[N, F]`; returns `[N, A]`
    fn mean_action(&self, nets: &Self::Nets, feat: Tensor<2>) -> Tensor<2>;
}

/// An algorithm's optimizers by name (checkpoint blobs `agent.optim.<name>`).
pub trait Optimizers: Clone {
    /// Each optimizer with its name.
    fn named(&self) -> Vec<(&'static str, &Adam)>;
    /// Each optimizer with its name, to restore.
    fn named_mut(&mut self) -> Vec<(&'static str, &mut Adam)>;
}

/// Implement [`Optimizers`] for a struct whose fields are all [`Adam`]s, each checkpointed under its
/// field's name: `optimizer_set!(LompoOptimizers { actor, critic });`.
macro_rules! optimizer_set {
    ($set:ty { $($field:ident),+ $(,)? }) => {
        impl $crate::learner::Optimizers for $set {
            fn named(&self) -> Vec<(&'static str, &lodac_nn::Adam)> {
                vec![$((stringify!($field), &self.$field)),+]
            }

            fn named_mut(&mut self) -> Vec<(&'static str, &mut lodac_nn::Adam)> {
                vec![$((stringify!($field), &mut self.$field)),+]
            }
        }
    };
}
pub(crate) use optimizer_set;

/// What one update reads.
pub struct UpdateInput<'a> {
    /// The rows from `B_latent`.
    pub real: &'a HostBatch,
    /// `real` followed by the rows from `B_synthetic`, on the device (paper section 5.1: the agents
    /// train on both halves).
    pub batch: Batch,
    /// Rows of `batch` from `B_latent` (the first ones).
    pub n_real: usize,
    /// This update's number, from 1.
    pub index: u64,
    /// Feature and action dimensions.
    pub dims: (usize, usize),
    /// The device of `batch`.
    pub device: &'a Device,
}

impl UpdateInput<'_> {
    /// The `B_latent` rows alone, on the device.
    pub fn real_batch(&self) -> Batch {
        Batch::from_host(self.real, self.dims.0, self.dims.1, self.device)
    }
}

/// An algorithm's learning state behind [`LatentAgent`]: its networks, optimizers, random streams
/// and update count.
pub struct Learner<A: Algorithm> {
    algo: A,
    feat_dim: usize,
    action_dim: usize,
    device: Device,
    /// The networks.
    pub nets: A::Nets,
    opt: A::Optimizers,
    /// The update stream, `seeds.child("update")`.
    rng: ChaCha8Rng,
    /// The rollout-action stream `seeds.child("act")` where [`Algorithm::OWN_ACT_STREAM`].
    act_rng: Option<ChaCha8Rng>,
    updates: u64,
}

impl<A: Algorithm> Learner<A> {
    /// Fresh networks drawn from `seeds.child("init")`, the update stream `seeds.child("update")` (and
    /// the action stream `seeds.child("act")` where the algorithm has one), for `feat_dim` latent
    /// features and `action_dim` actions.
    ///
    /// # Errors
    /// If `config` is invalid ([`Algorithm::new`]) or a dimension is 0.
    pub fn new(
        config: &A::Config,
        feat_dim: usize,
        action_dim: usize,
        seeds: &SeedTree,
        device: &Device,
    ) -> Result<Self, String> {
        let algo = A::new(config, action_dim)?;
        if feat_dim == 0 || action_dim == 0 {
            return Err(format!(
                "{}: feature dim {feat_dim} and action dim {action_dim} must be >= 1",
                A::NAME
            ));
        }
        let nets = seeded(device, seeds.child("init").seed_u64(), || {
            algo.nets(feat_dim, action_dim, device)
        });
        Ok(Self {
            opt: algo.optimizers(),
            algo,
            feat_dim,
            action_dim,
            device: device.clone(),
            nets,
            rng: seeds.child("update").rng(),
            act_rng: A::OWN_ACT_STREAM.then(|| seeds.child("act").rng()),
            updates: 0,
        })
    }

    /// The settings.
    pub fn config(&self) -> &A::Config {
        self.algo.config()
    }

    /// The update stream's position (ChaCha8 word position).
    pub fn rng_word_pos(&self) -> u128 {
        self.rng.get_word_pos()
    }

    /// Feature and action dimensions.
    pub fn dims(&self) -> (usize, usize) {
        (self.feat_dim, self.action_dim)
    }

    /// The device the networks live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// `[n, cols]` on the learner's device from row-major host data.
    ///
    /// # Panics
    /// If `data.len() != n * cols`.
    pub fn rows(&self, data: &[f32], n: usize, cols: usize) -> Tensor<2> {
        assert_eq!(
            data.len(),
            n * cols,
            "{}: expected {n} rows of {cols} floats, got {} floats",
            A::NAME,
            data.len()
        );
        Tensor::from_data(TensorData::new(data.to_vec(), [n, cols]), &self.device)
    }

    /// Features `[n, F]` on the device.
    ///
    /// # Panics
    /// If `feat.len() != n * F`.
    pub fn features(&self, feat: &[f32], n: usize) -> Tensor<2> {
        self.rows(feat, n, self.feat_dim)
    }

    fn stream_names(&self) -> Vec<(&'static str, &ChaCha8Rng)> {
        let mut streams = vec![("update", &self.rng)];
        streams.extend(self.act_rng.as_ref().map(|rng| ("act", rng)));
        streams
    }
}

impl<A: Algorithm> LatentAgent for Learner<A> {
    fn algo(&self) -> &'static str {
        A::NAME
    }

    fn batch_sizes(&self) -> (usize, usize) {
        self.algo.batch_sizes()
    }

    fn update(&mut self, real: &HostBatch, synthetic: &HostBatch) -> Vec<Metric> {
        let host = real.concat(synthetic);
        let step = UpdateInput {
            real,
            batch: Batch::from_host(&host, self.feat_dim, self.action_dim, &self.device),
            n_real: real.rewards.len(),
            index: self.updates + 1,
            dims: (self.feat_dim, self.action_dim),
            device: &self.device,
        };
        let metrics = self
            .algo
            .update(&mut self.nets, &mut self.opt, &step, &mut self.rng);
        self.updates += 1;
        metrics
    }

    fn act(&mut self, feat: &[f32], n: usize) -> Vec<f32> {
        let z = self.features(feat, n);
        let nets = untracked(&self.nets);
        let rng = self.act_rng.as_mut().unwrap_or(&mut self.rng);
        HostTensor::from_tensor(self.algo.act(&nets, z, rng)).data
    }

    fn mean_action(&self, feat: &[f32], n: usize) -> Vec<f32> {
        let z = self.features(feat, n);
        HostTensor::from_tensor(self.algo.mean_action(&untracked(&self.nets), z)).data
    }

    fn updates(&self) -> u64 {
        self.updates
    }

    /// Every parameter of the networks as `agent.<field path>` (`agent.actor.*`, `agent.critic.*`,
    /// ...), each optimizer as the blob `agent.optim.<name>`, and the JSON blob `agent.state`
    /// ([`AgentState`]: algorithm, update count, every stream).
    fn add_to_checkpoint(&self, w: &mut CheckpointWriter) {
        w.add_module(PREFIX, &self.nets);
        for (name, opt) in self.opt.named() {
            w.add_optimizer(&format!("{PREFIX}.optim.{name}"), opt);
        }
        AgentState::new(A::NAME, self.updates, &self.stream_names()).write(w);
    }

    /// Restores everything or, on an error, nothing: another agent's checkpoint is refused by its
    /// state blob before any module is read.
    fn load_from_checkpoint(&mut self, r: &CheckpointReader) -> Result<(), CheckpointError> {
        let state = AgentState::read(r, A::NAME)?;
        let rng = state.stream(r, "update")?;
        let act_rng = match self.act_rng {
            Some(_) => Some(state.stream(r, "act")?),
            None => None,
        };
        let nets = r.load_module_with_ids(PREFIX, self.nets.clone())?;
        let mut opt = self.opt.clone();
        for (name, slot) in opt.named_mut() {
            *slot = r.load_optimizer(&format!("{PREFIX}.optim.{name}"), slot.clone())?;
        }
        self.nets = nets;
        self.opt = opt;
        self.rng = rng;
        self.act_rng = act_rng;
        self.updates = state.updates;
        Ok(())
    }
}
