//! The `[env]` configuration: which task, image size, action repeat, episode length, stochastic reward.
//!
//! The `///` comments of the fields are the user-facing documentation of the configuration (they end up
//! in the JSON schema).

use lodac_core::EnvError;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::render::{MAX_IMAGE_SIZE, MIN_IMAGE_SIZE};

/// The environment: a task from the registry, and the wrappers around it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct EnvConfig {
    /// Task name, one of `lodac env list` (e.g. `point_mass_risky`, `cartpole_swingup`).
    pub task: String,
    /// Side of the square RGB image observation, in pixels (the paper and V-D4RL use 64).
    #[schemars(range(min = 16, max = 1024))]
    pub image_size: u32,
    /// Environment steps per agent action; rewards of the repeated steps are summed, as in DMC and V-D4RL.
    /// Omitted: the task's default (1 for `point_mass_risky`, 2 for the DMC tasks as in V-D4RL).
    #[schemars(range(min = 1, max = 1000))]
    pub action_repeat: Option<u32>,
    /// Episode length in environment steps (before action repeat), after which the episode is truncated.
    /// Omitted: the task's default (100 for `point_mass_risky`, 1000 for the DMC tasks).
    #[schemars(range(min = 1, max = 1000000))]
    pub episode_steps: Option<u32>,
    /// The stochastic reward of the paper's App. B, applied to every agent step.
    pub stochastic_reward: StochasticRewardConfig,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            task: crate::point_mass_risky::NAME.to_string(),
            image_size: 64,
            action_repeat: None,
            episode_steps: None,
            stochastic_reward: StochasticRewardConfig::default(),
        }
    }
}

/// The stochastic reward of the paper's App. B: `r_t = r(s_t, a_t) - lambda * 1{r(s_t, a_t) > r_bar} * B(p0)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct StochasticRewardConfig {
    /// Whether to apply the stochastic reward.
    pub enabled: bool,
    /// Size of the penalty, `lambda` (the paper uses 8).
    #[schemars(range(min = 0.0, max = 1000000.0))]
    pub lambda: f32,
    /// Probability of the penalty on a step whose reward exceeds `r_bar`, `p0` (the paper uses 0.1).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub p0: f32,
    /// Threshold `r_bar` on the agent-step reward (after action repeat). The paper calibrates it per dataset
    /// so that about half of the transitions exceed it. Omitted: the task's default times the action repeat.
    pub r_bar: Option<f32>,
    /// Seed of the penalty stream, combined with each episode's reset seed, so the penalties are a pure
    /// function of (this seed, reset seed, step index).
    pub seed: u64,
}

impl Default for StochasticRewardConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            lambda: 8.0,
            p0: 0.1,
            r_bar: None,
            seed: 0,
        }
    }
}

impl EnvConfig {
    /// Checks the ranges that serde cannot (the same as the schema's).
    pub fn validate(&self) -> Result<(), EnvError> {
        let bad = |msg: String| Err(EnvError::Config(msg));
        if !(MIN_IMAGE_SIZE..=MAX_IMAGE_SIZE).contains(&self.image_size) {
            return bad(format!(
                "image_size = {} is outside [{MIN_IMAGE_SIZE}, {MAX_IMAGE_SIZE}]",
                self.image_size
            ));
        }
        if let Some(r) = self.action_repeat
            && !(1..=1000).contains(&r)
        {
            return bad(format!("action_repeat = {r} is outside [1, 1000]"));
        }
        if let Some(n) = self.episode_steps
            && !(1..=1_000_000).contains(&n)
        {
            return bad(format!("episode_steps = {n} is outside [1, 1000000]"));
        }
        let sr = &self.stochastic_reward;
        if !(sr.lambda.is_finite() && sr.lambda >= 0.0) {
            return bad(format!(
                "stochastic_reward.lambda = {} must be finite and >= 0",
                sr.lambda
            ));
        }
        if !(0.0..=1.0).contains(&sr.p0) {
            return bad(format!(
                "stochastic_reward.p0 = {} is outside [0, 1]",
                sr.p0
            ));
        }
        if let Some(r) = sr.r_bar
            && !r.is_finite()
        {
            return bad(format!("stochastic_reward.r_bar = {r} must be finite"));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_fill_omitted_fields_and_unknown_fields_fail() {
        let c: EnvConfig =
            toml::from_str("task = \"cartpole_swingup\"\n[stochastic_reward]\nenabled = true\n")
                .expect("parse");
        assert_eq!(c.image_size, 64);
        assert!(c.stochastic_reward.enabled);
        assert_eq!(c.stochastic_reward.lambda, 8.0);
        assert_eq!(c.stochastic_reward.p0, 0.1);
        assert!(toml::from_str::<EnvConfig>("imagesize = 3").is_err());
        assert!(toml::from_str::<EnvConfig>("[stochastic_reward]\nlamda = 3.0").is_err());
    }

    #[test]
    fn validate_rejects_out_of_range() {
        assert!(EnvConfig::default().validate().is_ok());
        let c = EnvConfig {
            image_size: 8,
            ..EnvConfig::default()
        };
        assert!(c.validate().is_err());
        let mut c = EnvConfig::default();
        c.stochastic_reward.p0 = 1.5;
        let err = c.validate().expect_err("p0");
        assert!(err.to_string().contains("p0"), "{err}");
    }

    #[test]
    fn schema_documents_every_field() {
        let schema = serde_json::to_value(schemars::schema_for!(EnvConfig)).expect("schema");
        let text = schema.to_string();
        for field in [
            "task",
            "image_size",
            "action_repeat",
            "episode_steps",
            "lambda",
            "p0",
            "r_bar",
            "seed",
        ] {
            assert!(text.contains(field), "{field}");
        }
        assert!(text.contains("App. B"));
    }
}
