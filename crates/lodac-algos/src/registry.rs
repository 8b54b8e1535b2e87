//! The offline algorithms by name (`--algo`) and how to build each one's agent: the one place that
//! lists them, so that the binary only parses and dispatches.

use lodac_core::SeedTree;
use lodac_core::risk::RiskMeasure;
use lodac_nn::Device;
use serde::{Deserialize, Serialize};

use crate::agent::LatentAgent;
use crate::learner::{Algorithm, Learner};
use crate::{Combo, ComboConfig, Lodac, LodacConfig, LodacO, LodacOConfig, Lompo, LompoConfig};

/// The offline algorithms (`--algo`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    /// LODAC: IQN critic with the CQL penalty, actor on the risk measure of `[lodac]` (CVaR_0.7).
    Lodac,
    /// LODAC with the risk-neutral measure (the quickstart's comparison).
    LodacNeutral,
    /// LOMPO: reward penalty from the prior ensemble, twin MSE critics, deterministic actor (`[lompo]`).
    Lompo,
    /// COMBO: SAC with a CQL regulariser on model state-actions (`[combo]`).
    Combo,
    /// LODAC-O: O-RAAC in latent space: IQN critic, VAE of the behaviour actions, perturbation actor
    /// on CVaR_0.7 (`[lodac_o]`).
    LodacO,
}

impl Algo {
    /// Every algorithm, in the order of the paper's tables (LODAC-neutral after LODAC).
    pub const ALL: [Algo; 5] = [
        Algo::Lodac,
        Algo::LodacNeutral,
        Algo::Lompo,
        Algo::Combo,
        Algo::LodacO,
    ];

    /// The name as on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Algo::Lodac => "lodac",
            Algo::LodacNeutral => "lodac-neutral",
            Algo::Lompo => "lompo",
            Algo::Combo => "combo",
            Algo::LodacO => "lodac-o",
        }
    }

    /// The configuration section it reads (LODAC-neutral reads `[lodac]`).
    pub fn section(self) -> &'static str {
        match self {
            Algo::Lodac | Algo::LodacNeutral => "lodac",
            Algo::Lompo => "lompo",
            Algo::Combo => "combo",
            Algo::LodacO => "lodac_o",
        }
    }
}

/// `[lodac]` with the risk-neutral measure: the quickstart's baseline, identical to LODAC but for the
/// actor's objective (the expectation of the return quantiles instead of their CVaR).
pub fn lodac_neutral(config: &LodacConfig) -> LodacConfig {
    LodacConfig {
        risk: RiskMeasure::Neutral,
        ..config.clone()
    }
}

/// The algorithm sections of a configuration.
#[derive(Clone, Copy, Debug)]
pub struct AlgoConfigs<'a> {
    /// `[lodac]` (LODAC and LODAC-neutral).
    pub lodac: &'a LodacConfig,
    /// `[lompo]`.
    pub lompo: &'a LompoConfig,
    /// `[combo]`.
    pub combo: &'a ComboConfig,
    /// `[lodac_o]`.
    pub lodac_o: &'a LodacOConfig,
}

impl AlgoConfigs<'_> {
    /// The settings `algo` trains with, as JSON (part of the pipeline's content address).
    ///
    /// # Errors
    /// If a config does not serialise (it always does: plain numbers, strings and lists).
    pub fn settings_json(&self, algo: Algo) -> Result<serde_json::Value, serde_json::Error> {
        match algo {
            Algo::Lodac => serde_json::to_value(self.lodac),
            Algo::LodacNeutral => serde_json::to_value(lodac_neutral(self.lodac)),
            Algo::Lompo => serde_json::to_value(self.lompo),
            Algo::Combo => serde_json::to_value(self.combo),
            Algo::LodacO => serde_json::to_value(self.lodac_o),
        }
    }

    /// The agent of `algo` for features of `feat_dim` and actions of `action_dim`, its parameters and
    /// streams from `seeds`. Also returns the reward penalty `lambda` for the synthetic rollouts
    /// (LOMPO's, LODAC's when `lodac.penalty_lambda` is set; 0 for the other algorithms).
    ///
    /// # Errors
    /// If the algorithm's config is invalid or a dimension is 0.
    pub fn build(
        &self,
        algo: Algo,
        (feat_dim, action_dim): (usize, usize),
        seeds: &SeedTree,
        device: &Device,
    ) -> Result<(Box<dyn LatentAgent>, f32), String> {
        fn boxed<A: Algorithm + 'static>(
            config: &A::Config,
            (feat_dim, action_dim): (usize, usize),
            seeds: &SeedTree,
            device: &Device,
        ) -> Result<Box<dyn LatentAgent>, String> {
            Ok(Box::new(Learner::<A>::new(
                config, feat_dim, action_dim, seeds, device,
            )?))
        }
        let dims = (feat_dim, action_dim);
        Ok(match algo {
            Algo::Lodac => (
                boxed::<Lodac>(self.lodac, dims, seeds, device)?,
                self.lodac.penalty_lambda,
            ),
            Algo::LodacNeutral => {
                let neutral = lodac_neutral(self.lodac);
                (
                    boxed::<Lodac>(&neutral, dims, seeds, device)?,
                    neutral.penalty_lambda,
                )
            }
            Algo::Lompo => (
                boxed::<Lompo>(self.lompo, dims, seeds, device)?,
                self.lompo.penalty_lambda,
            ),
            Algo::Combo => (boxed::<Combo>(self.combo, dims, seeds, device)?, 0.0),
            Algo::LodacO => (boxed::<LodacO>(self.lodac_o, dims, seeds, device)?, 0.0),
        })
    }
}
