//! Training the world model: the pure update [`train_step`], the [`WorldModelLearner`] that owns the
//! model and optimizer, checkpoints, and open-loop predictions for image summaries.

use std::path::Path;

use rand::Rng;

use lodac_nn::{
    Adam, CheckpointReader, CheckpointWriter, Device, Module, Tensor, WorldModel, standard_normal,
    tensor_to_images,
};

use super::config::WorldModelConfig;
use super::loss::{KlConfig, WmBatch, WmNoise, elbo};

/// What one update measured (host numbers, read once per step).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WmMetrics {
    /// The loss minimised (negative ELBO with the KL settings applied).
    pub loss: f32,
    /// Image log-likelihood, mean over `B x T` (summed over pixels).
    pub image_ll: f32,
    /// Reward log-likelihood, mean over `B x T`.
    pub reward_ll: f32,
    /// Mean `KL(posterior || prior)` before free nats and scale.
    pub kl: f32,
    /// The KL term as it entered the loss.
    pub kl_loss: f32,
    /// Global gradient norm before clipping.
    pub grad_norm: f32,
}

/// Why a world-model operation failed on user input.
#[derive(Debug, thiserror::Error)]
pub enum WorldModelError {
    /// The batch's buffers do not match its shape, or it does not fit the model.
    #[error("{0}")]
    Batch(String),
    /// The configuration is invalid.
    #[error("{0}")]
    Config(String),
    /// The checkpoint could not be read or does not belong to this model.
    #[error(transparent)]
    Checkpoint(#[from] lodac_nn::CheckpointError),
    /// The checkpoint was written for a different world model.
    #[error("checkpoint {path}: written for a different world model: {message}")]
    Mismatch {
        /// The file.
        path: String,
        /// What differs.
        message: String,
    },
    /// A loss became NaN or infinite, or beyond [`crate::shared::DIVERGENCE_BOUND`].
    #[error(
        "world model: the loss diverged at step {step} (not finite, or beyond +-{:e}: {metrics:?})",
        crate::shared::DIVERGENCE_BOUND
    )]
    NonFinite {
        /// The step.
        step: u64,
        /// The metrics of that step.
        metrics: WmMetrics,
    },
}

fn kl_config(cfg: &WorldModelConfig) -> KlConfig {
    KlConfig {
        scale: cfg.kl_scale,
        free_nats: cfg.free_nats,
        balance: cfg.kl_balance,
    }
}

/// Check that a batch fits the model: buffer lengths, image size 64x64, action size.
pub fn check_batch(model: &WorldModel, batch: &WmBatch) -> Result<(), WorldModelError> {
    batch.check().map_err(WorldModelError::Batch)?;
    if (batch.height, batch.width) != (64, 64) {
        return Err(WorldModelError::Batch(format!(
            "world model needs 64x64 images, the batch has {}x{}",
            batch.height, batch.width
        )));
    }
    let a = model.rssm.action_size();
    if batch.action_dim != a {
        return Err(WorldModelError::Batch(format!(
            "world model was built for {a}-d actions, the batch has {}",
            batch.action_dim
        )));
    }
    Ok(())
}

/// One update of eq. 7: draw the noise from `rng` (heads, then posterior normals), compute the loss,
/// backpropagate, clip and step Adam. Pure apart from `opt`'s moments: the same model, optimizer state,
/// batch and generator state give the same result.
///
/// # Panics
/// If the batch does not fit the model (see [`check_batch`]).
pub fn train_step<R: Rng + ?Sized>(
    model: WorldModel,
    opt: &mut Adam,
    batch: &WmBatch,
    cfg: &WorldModelConfig,
    rng: &mut R,
    device: &Device,
) -> (WorldModel, WmMetrics) {
    let noise = WmNoise::for_batch(rng, &model, batch);
    let terms = elbo(&model, batch, &noise, kl_config(cfg), device);
    let scalars = Tensor::cat(
        vec![
            terms.loss.clone().detach(),
            terms.image_ll.detach(),
            terms.reward_ll.detach(),
            terms.kl.detach(),
            terms.kl_loss.detach(),
        ],
        0,
    );
    let (model, grad_norm) = opt.step(model, terms.loss);
    // One read-back for all five scalars.
    let v = scalars
        .into_data()
        .try_into_vec::<f32>()
        .unwrap_or_else(|_| vec![f32::NAN; 5]);
    let metrics = WmMetrics {
        loss: v[0],
        image_ll: v[1],
        reward_ll: v[2],
        kl: v[3],
        kl_loss: v[4],
        grad_norm: grad_norm.to_f32(),
    };
    (model, metrics)
}

/// The loss terms of one batch without an update (evaluation).
pub fn evaluate<R: Rng + ?Sized>(
    model: &WorldModel,
    batch: &WmBatch,
    cfg: &WorldModelConfig,
    rng: &mut R,
    device: &Device,
) -> WmMetrics {
    let model = model.clone().no_grad();
    let noise = WmNoise::for_batch(rng, &model, batch);
    let t = elbo(&model, batch, &noise, kl_config(cfg), device);
    WmMetrics {
        loss: t.loss.into_scalar::<f32>(),
        image_ll: t.image_ll.into_scalar::<f32>(),
        reward_ll: t.reward_ll.into_scalar::<f32>(),
        kl: t.kl.into_scalar::<f32>(),
        kl_loss: t.kl_loss.into_scalar::<f32>(),
        grad_norm: 0.0,
    }
}

/// The world model, its optimizer and its step count.
pub struct WorldModelLearner {
    /// The networks (always `Some` between calls; taken by value during an update, as burn's optimizer
    /// consumes the module).
    model: Option<WorldModel>,
    /// Adam with LOMPO's settings ([`WorldModelConfig::adam`]).
    pub opt: Adam,
    /// The configuration.
    pub config: WorldModelConfig,
    /// Action size.
    pub action_dim: usize,
    /// Updates done.
    pub step: u64,
    device: Device,
}

impl WorldModelLearner {
    /// A fresh model on `device`. Parameters come from the backend generator: call
    /// `lodac_nn::seed(device, ..)` first for reproducible weights.
    pub fn new(
        config: WorldModelConfig,
        action_dim: usize,
        device: &Device,
    ) -> Result<Self, WorldModelError> {
        config.validate().map_err(WorldModelError::Config)?;
        if action_dim == 0 {
            return Err(WorldModelError::Config(
                "world model: action_dim must be positive".into(),
            ));
        }
        Ok(Self {
            model: Some(config.net(action_dim).init(device)),
            opt: config.adam().init(),
            config,
            action_dim,
            step: 0,
            device: device.clone(),
        })
    }

    /// The networks.
    pub fn model(&self) -> &WorldModel {
        self.model
            .as_ref()
            .expect("world model present between updates")
    }

    /// Replace the networks (e.g. with ones loaded elsewhere).
    pub fn set_model(&mut self, model: WorldModel) {
        self.model = Some(model);
    }

    /// The device the model lives on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// One update ([`train_step`]) after checking the batch; a NaN or infinite loss is an error.
    pub fn train_step<R: Rng + ?Sized>(
        &mut self,
        batch: &WmBatch,
        rng: &mut R,
    ) -> Result<WmMetrics, WorldModelError> {
        check_batch(self.model(), batch)?;
        let model = self
            .model
            .take()
            .expect("world model present between updates");
        let (model, metrics) =
            train_step(model, &mut self.opt, batch, &self.config, rng, &self.device);
        self.model = Some(model);
        self.step += 1;
        if crate::shared::diverged(f64::from(metrics.loss)) {
            return Err(WorldModelError::NonFinite {
                step: self.step,
                metrics,
            });
        }
        Ok(metrics)
    }

    /// The checkpoint's config entry: the world-model config and the action size.
    fn meta_config(&self) -> serde_json::Value {
        serde_json::json!({ "world_model": self.config, "action_dim": self.action_dim })
    }

    /// Write the model (tensors under `wm.`, with their parameter ids) and Adam's moments (blob
    /// `optim.wm`) with the config and step, atomically, so that [`load`](Self::load) continues training
    /// exactly where it stopped.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), WorldModelError> {
        let mut w = CheckpointWriter::new(self.step, self.meta_config());
        w.add_module("wm", self.model())
            .add_optimizer("optim.wm", &self.opt);
        w.save(path)?;
        Ok(())
    }

    /// Load a checkpoint written by [`save`](Self::save) for this same config and action size. A
    /// checkpoint of another config (any key of the network shape) or action size is a
    /// [`WorldModelError::Mismatch`] naming the key; a corrupt file or a tensor of another shape is a
    /// [`WorldModelError::Checkpoint`].
    pub fn load(&mut self, path: impl AsRef<Path>) -> Result<(), WorldModelError> {
        let path = path.as_ref();
        let reader = CheckpointReader::open(path)?;
        let theirs = &reader.meta().config;
        let ours = self.meta_config();
        let mismatch = |message: String| WorldModelError::Mismatch {
            path: path.display().to_string(),
            message,
        };
        if theirs.get("action_dim") != ours.get("action_dim") {
            return Err(mismatch(format!(
                "action_dim is {} there, {} here",
                theirs.get("action_dim").unwrap_or(&serde_json::Value::Null),
                self.action_dim
            )));
        }
        for key in ["stoch", "deter", "hidden", "heads", "depth", "min_std"] {
            let a = theirs.get("world_model").and_then(|w| w.get(key));
            let b = ours.get("world_model").and_then(|w| w.get(key));
            if a != b {
                return Err(mismatch(format!(
                    "world_model.{key} is {} there, {} here",
                    a.unwrap_or(&serde_json::Value::Null),
                    b.unwrap_or(&serde_json::Value::Null)
                )));
            }
        }
        let fresh = self.config.net(self.action_dim).init(&self.device);
        self.model = Some(reader.load_module_with_ids("wm", fresh)?);
        self.opt = reader.load_optimizer("optim.wm", self.opt.clone())?;
        self.step = reader.meta().step;
        Ok(())
    }
}

/// Open-loop predictions for image summaries: the posterior on the first `context` frames, then the
/// prior with the recorded actions (Dreamer's `video_pred`), decoded.
#[derive(Clone, Debug, PartialEq)]
pub struct OpenLoop {
    /// `B`.
    pub batch: usize,
    /// `T`.
    pub seq_len: usize,
    /// Frames given to the posterior.
    pub context: usize,
    /// `u8` `[B, T, 64, 64, 3]`: the data.
    pub truth: Vec<u8>,
    /// `u8` `[B, T, 64, 64, 3]`: reconstructions for `t < context`, open-loop predictions after.
    pub model: Vec<u8>,
    /// `[B, T]`: the reward head's mean at the same features as `model`.
    pub reward: Vec<f32>,
}

impl OpenLoop {
    /// One `u8` RGB image `[3B * 64, T * 64, 3]`: for each sequence a row of truth, a row of model
    /// frames, and a row of `|truth - model|` (Dreamer's openl summary). Returns `(pixels, height,
    /// width)`.
    pub fn grid(&self) -> (Vec<u8>, usize, usize) {
        let (b, t, s) = (self.batch, self.seq_len, 64usize);
        let (height, width) = (3 * b * s, t * s);
        let mut out = vec![0u8; height * width * 3];
        for i in 0..b {
            for j in 0..t {
                let frame = (i * t + j) * s * s * 3;
                for y in 0..s {
                    for x in 0..s {
                        for c in 0..3 {
                            let p = frame + (y * s + x) * 3 + c;
                            let (tv, mv) = (self.truth[p], self.model[p]);
                            let rows = [tv, mv, tv.abs_diff(mv)];
                            for (r, v) in rows.into_iter().enumerate() {
                                let yy = (3 * i + r) * s + y;
                                out[(yy * width + j * s + x) * 3 + c] = v;
                            }
                        }
                    }
                }
            }
        }
        (out, height, width)
    }
}

/// Open-loop prediction on a batch (no gradients): posterior over frames `0..context`, then from its
/// last state the prior with `action[:, t]` for `t = context..T` (a random head per step, as in
/// training), every state decoded. LOMPO/Dreamer use `context = 5`.
///
/// # Panics
/// If `context` is 0 or not below `T`, or the batch does not fit the model.
pub fn open_loop<R: Rng + ?Sized>(
    model: &WorldModel,
    batch: &WmBatch,
    context: usize,
    rng: &mut R,
    device: &Device,
) -> OpenLoop {
    let (b, t) = (batch.batch, batch.seq_len);
    assert!(
        context > 0 && context < t,
        "open_loop: context {context} for T = {t}"
    );
    let model = model.clone().no_grad();
    let rssm = &model.rssm;
    let (s, a) = (rssm.stoch_size(), batch.action_dim);
    let images = batch.images(device);
    let embed = model.encoder.forward(images);
    let e = embed.dims()[1];
    let embed = embed.reshape([b, t, e]).narrow(1, 0, context);
    let actions = batch.actions(device);
    let is_first: Vec<bool> = (0..b)
        .flat_map(|i| batch.is_first[i * t..i * t + context].iter().copied())
        .collect();
    let noise = lodac_nn::normal_tensor(rng, b * context, s, device).reshape([b, context, s]);
    let post = rssm.observe(
        embed,
        actions.clone().narrow(1, 0, context),
        &is_first,
        noise,
        None,
    );
    let mut feats = vec![post.feature()];
    let last = |x: Tensor<3>| {
        let [bb, _, d] = x.dims();
        x.narrow(1, context - 1, 1).reshape([bb, d])
    };
    let (mut deter, mut stoch) = (last(post.deter.clone()), last(post.stoch.clone()));
    for step in context..t {
        let k = rand::RngExt::random_range(rng, 0..rssm.heads());
        let act = actions.clone().narrow(1, step, 1).reshape([b, a]);
        let eps = Tensor::from_data(
            lodac_nn::TensorData::new(standard_normal(rng, b * s), [b, s]),
            device,
        );
        let (d2, s2, _, _) = rssm.imagine_step(deter, stoch, act, eps, k);
        deter = d2;
        stoch = s2;
        feats.push(Tensor::cat(vec![deter.clone(), stoch.clone()], 1).unsqueeze_dim::<3>(1));
    }
    let feat = Tensor::cat(feats, 1);
    let f = feat.dims()[2];
    let feat = feat.reshape([b * t, f]);
    let reward = model
        .reward_mean(feat.clone())
        .into_data()
        .try_into_vec::<f32>()
        .unwrap_or_default();
    let recon = model.decoder.forward(feat);
    let host = recon.into_data().try_into_vec::<f32>().unwrap_or_default();
    OpenLoop {
        batch: b,
        seq_len: t,
        context,
        truth: batch.image.clone(),
        model: tensor_to_images(&host, b * t, 64, 64),
        reward,
    }
}

/// Parameter count of a model (for comparing with the PyTorch peer).
pub fn num_params(model: &WorldModel) -> usize {
    Module::num_params(model)
}
