//! One episode in memory, in Dreamer's row alignment (see the crate docs), with every array flat and
//! contiguous so a folder of episodes costs its raw size and sampling is a handful of `memcpy`s.

use std::path::Path;

use crate::error::DataError;

/// One episode of `T` rows. Row `t` holds the observation at `t` and the action and reward that led to
/// it; row 0's `action` and `reward` are reset placeholders (zeros) and `is_first[0]` is true. The
/// transition `t -> t + 1` is therefore `(obs_t, action[t + 1], reward[t + 1], obs_{t + 1})`.
///
/// Fields are public for building and relabelling; [`Episode::check`] (run by every writer and loader)
/// enforces the shapes documented on each field.
#[derive(Clone, Debug, PartialEq)]
pub struct Episode {
    /// Image height `H`.
    pub height: usize,
    /// Image width `W`.
    pub width: usize,
    /// RGB frames, `u8` `[T, H, W, 3]` row-major (`image[((t * H + y) * W + x) * 3 + c]`).
    pub image: Vec<u8>,
    /// Action dimension `A`.
    pub action_dim: usize,
    /// `[T, A]`; `action[t]` led to row `t`, row 0 is zeros.
    pub action: Vec<f32>,
    /// `[T]`; the reward the agent trains on (penalised if stochastic relabelling was applied);
    /// `reward[0]` is a placeholder.
    pub reward: Vec<f32>,
    /// `[T]`; 0 where the episode terminated (a true terminal, not a time limit), else 1.
    pub discount: Vec<f32>,
    /// `[T]`; true at row 0 only.
    pub is_first: Vec<bool>,
    /// `[T]`; true at the last row only.
    pub is_last: Vec<bool>,
    /// `[T]`; true at the last row if the episode ended in a terminal state.
    pub is_terminal: Vec<bool>,
    /// Low-dimensional state `[T, S]` with `S = state_dim`, if recorded (ours; not in V-D4RL).
    pub state: Option<Vec<f32>>,
    /// `S`, 0 when `state` is `None`.
    pub state_dim: usize,
    /// `[T]`; the reward before stochastic relabelling, if recorded (ours; not in V-D4RL).
    pub reward_clean: Option<Vec<f32>>,
    /// Physics state `[T, P]` with `P = physics_dim` (f64), so frames can be re-rendered.
    pub physics: Option<Vec<f64>>,
    /// `P`, 0 when `physics` is `None`.
    pub physics_dim: usize,
}

/// Bytes per image pixel (RGB).
pub const CHANNELS: usize = 3;

impl Episode {
    /// An episode with its first row: the reset observation `image0` (`[H, W, 3]`) and, if the dataset
    /// records them, the state (`[S]`) and physics (`[P]`) at reset. The placeholder action and reward
    /// are zeros, as Dreamer stores them.
    pub fn start(
        height: usize,
        width: usize,
        action_dim: usize,
        image0: &[u8],
        state0: Option<&[f32]>,
        physics0: Option<&[f64]>,
    ) -> Self {
        Self {
            height,
            width,
            image: image0.to_vec(),
            action_dim,
            action: vec![0.0; action_dim],
            reward: vec![0.0],
            discount: vec![1.0],
            is_first: vec![true],
            is_last: vec![false],
            is_terminal: vec![false],
            state: state0.map(<[f32]>::to_vec),
            state_dim: state0.map_or(0, <[f32]>::len),
            reward_clean: Some(vec![0.0]),
            physics: physics0.map(<[f64]>::to_vec),
            physics_dim: physics0.map_or(0, <[f64]>::len),
        }
    }

    /// Append the row reached by taking `action` from the last row: the new observation (`image` `[H, W, 3]`,
    /// `state` `[S]`, `physics` `[P]`), the reward for the transition, and whether the episode ended here
    /// (`terminal`: a true terminal, discount 0; `last`: any end, a time limit included). The clean reward
    /// is recorded as the reward; relabelling (App. B) happens later on the whole dataset.
    #[allow(clippy::too_many_arguments)]
    pub fn push(
        &mut self,
        action: &[f32],
        reward: f32,
        image: &[u8],
        state: Option<&[f32]>,
        physics: Option<&[f64]>,
        terminal: bool,
        last: bool,
    ) {
        self.action.extend_from_slice(action);
        self.reward.push(reward);
        if let Some(clean) = &mut self.reward_clean {
            clean.push(reward);
        }
        self.discount.push(if terminal { 0.0 } else { 1.0 });
        self.is_first.push(false);
        self.is_last.push(last || terminal);
        self.is_terminal.push(terminal);
        self.image.extend_from_slice(image);
        if let (Some(buf), Some(s)) = (&mut self.state, state) {
            buf.extend_from_slice(s);
        }
        if let (Some(buf), Some(p)) = (&mut self.physics, physics) {
            buf.extend_from_slice(p);
        }
    }

    /// Number of rows `T` (one more than the number of transitions).
    pub fn len(&self) -> usize {
        self.reward.len()
    }

    /// True for an episode with no rows (never valid; see [`Episode::check`]).
    pub fn is_empty(&self) -> bool {
        self.reward.is_empty()
    }

    /// Number of transitions, `T - 1`.
    pub fn transitions(&self) -> usize {
        self.len().saturating_sub(1)
    }

    /// Keep only the first `rows` rows (at least 1); the new last row is marked `is_last`. Used to cut the
    /// final episode of a generated dataset to an exact transition count.
    pub fn truncate(&mut self, rows: usize) {
        let rows = rows.max(1);
        if rows >= self.len() {
            return;
        }
        let frame = self.frame_bytes();
        self.image.truncate(rows * frame);
        self.action.truncate(rows * self.action_dim);
        self.reward.truncate(rows);
        self.discount.truncate(rows);
        self.is_first.truncate(rows);
        self.is_last.truncate(rows);
        self.is_terminal.truncate(rows);
        if let Some(state) = &mut self.state {
            state.truncate(rows * self.state_dim);
        }
        if let Some(clean) = &mut self.reward_clean {
            clean.truncate(rows);
        }
        if let Some(physics) = &mut self.physics {
            physics.truncate(rows * self.physics_dim);
        }
        if let Some(last) = self.is_last.last_mut() {
            *last = true;
        }
    }

    /// Bytes of one frame, `H * W * 3`.
    pub fn frame_bytes(&self) -> usize {
        self.height * self.width * CHANNELS
    }

    /// Frame `t`, `[H, W, 3]`.
    pub fn frame(&self, t: usize) -> &[u8] {
        let n = self.frame_bytes();
        &self.image[t * n..(t + 1) * n]
    }

    /// The action of row `t`, `[A]` (the action that led to observation `t`).
    pub fn action_at(&self, t: usize) -> &[f32] {
        &self.action[t * self.action_dim..(t + 1) * self.action_dim]
    }

    /// The state of row `t`, `[S]`, if recorded.
    pub fn state_at(&self, t: usize) -> Option<&[f32]> {
        let s = self.state_dim;
        self.state.as_ref().map(|v| &v[t * s..(t + 1) * s])
    }

    /// The undiscounted return: the sum of `reward[1..]` (row 0's reward is a placeholder).
    pub fn episode_return(&self) -> f64 {
        self.reward.iter().skip(1).map(|&r| f64::from(r)).sum()
    }

    /// The undiscounted return of the clean rewards, if recorded.
    pub fn clean_return(&self) -> Option<f64> {
        self.reward_clean
            .as_ref()
            .map(|c| c.iter().skip(1).map(|&r| f64::from(r)).sum())
    }

    /// Bytes held by this episode's arrays.
    pub fn memory_bytes(&self) -> usize {
        self.image.len()
            + 4 * (self.action.len() + self.reward.len() + self.discount.len())
            + 3 * self.len()
            + 4 * self.state.as_ref().map_or(0, Vec::len)
            + 4 * self.reward_clean.as_ref().map_or(0, Vec::len)
            + 8 * self.physics.as_ref().map_or(0, Vec::len)
    }

    /// Check every invariant: array lengths agree with `T` and the fixed dimensions, at least two rows,
    /// finite floats, `is_first` true at row 0 only, `is_last` true at the last row only, `is_terminal`
    /// only on the last row, discounts in `[0, 1]`. `path` names the file in the error.
    pub fn check(&self, path: &Path) -> Result<(), DataError> {
        let t = self.len();
        if self.height == 0 || self.width == 0 {
            return Err(DataError::Shape {
                path: path.to_path_buf(),
                key: "image".into(),
                expected: "(T, H, W, 3) with H, W > 0".into(),
                found: vec![t as u64, self.height as u64, self.width as u64, 3],
            });
        }
        let per_step = |key: &str, len: usize, width: usize| -> Result<(), DataError> {
            if len.checked_div(width) != Some(t) || !len.is_multiple_of(width) {
                Err(DataError::Length {
                    path: path.to_path_buf(),
                    key: key.into(),
                    reference: "reward".into(),
                    expected: t,
                    found: len.checked_div(width).unwrap_or(len),
                })
            } else {
                Ok(())
            }
        };
        per_step("image", self.image.len(), self.frame_bytes())?;
        per_step("action", self.action.len(), self.action_dim.max(1))?;
        if self.action_dim == 0 {
            return Err(DataError::Shape {
                path: path.to_path_buf(),
                key: "action".into(),
                expected: "(T, A) with A > 0".into(),
                found: vec![t as u64, 0],
            });
        }
        per_step("discount", self.discount.len(), 1)?;
        per_step("is_first", self.is_first.len(), 1)?;
        per_step("is_last", self.is_last.len(), 1)?;
        per_step("is_terminal", self.is_terminal.len(), 1)?;
        if let Some(state) = &self.state {
            per_step("state", state.len(), self.state_dim)?;
            check_finite(path, "state", state.iter().map(|&x| f64::from(x)))?;
        }
        if let Some(clean) = &self.reward_clean {
            per_step("reward_clean", clean.len(), 1)?;
            check_finite(path, "reward_clean", clean.iter().map(|&x| f64::from(x)))?;
        }
        if let Some(physics) = &self.physics {
            per_step("physics", physics.len(), self.physics_dim)?;
            check_finite(path, "physics", physics.iter().copied())?;
        }
        if t < 2 {
            return Err(DataError::invalid(
                path,
                "reward",
                format!("episode has {t} rows; at least 2 (one transition) are needed"),
            ));
        }
        check_finite(path, "action", self.action.iter().map(|&x| f64::from(x)))?;
        check_finite(path, "reward", self.reward.iter().map(|&x| f64::from(x)))?;
        check_finite(
            path,
            "discount",
            self.discount.iter().map(|&x| f64::from(x)),
        )?;
        if let Some(i) = self.discount.iter().position(|d| !(0.0..=1.0).contains(d)) {
            return Err(DataError::invalid(
                path,
                "discount",
                format!("discount[{i}] = {} is outside [0, 1]", self.discount[i]),
            ));
        }
        if !self.is_first[0] {
            return Err(DataError::invalid(
                path,
                "is_first",
                "is_first[0] is false: an episode file must start at a reset",
            ));
        }
        if let Some(i) = self.is_first.iter().skip(1).position(|&f| f) {
            return Err(DataError::invalid(
                path,
                "is_first",
                format!(
                    "is_first[{}] is true: one file must hold exactly one episode",
                    i + 1
                ),
            ));
        }
        if !self.is_last[t - 1] {
            return Err(DataError::invalid(
                path,
                "is_last",
                format!("is_last[{}] (the last row) is false", t - 1),
            ));
        }
        if let Some(i) = self.is_last[..t - 1].iter().position(|&f| f) {
            return Err(DataError::invalid(
                path,
                "is_last",
                format!("is_last[{i}] is true before the last row {}", t - 1),
            ));
        }
        if let Some(i) = self.is_terminal[..t - 1].iter().position(|&f| f) {
            return Err(DataError::invalid(
                path,
                "is_terminal",
                format!("is_terminal[{i}] is true before the last row {}", t - 1),
            ));
        }
        Ok(())
    }
}

/// The first NaN or infinite value of `values`, as an error naming `key`.
pub(crate) fn check_finite(
    path: &Path,
    key: &str,
    values: impl Iterator<Item = f64>,
) -> Result<(), DataError> {
    for (index, value) in values.enumerate() {
        if !value.is_finite() {
            return Err(DataError::NonFinite {
                path: path.to_path_buf(),
                key: key.into(),
                index,
                value,
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> Episode {
        let mut ep = Episode::start(2, 2, 1, &[0; 12], Some(&[0.5]), None);
        ep.push(&[0.1], 1.0, &[1; 12], Some(&[0.6]), None, false, false);
        ep.push(&[0.2], 2.0, &[2; 12], Some(&[0.7]), None, true, false);
        ep
    }

    #[test]
    fn builder_follows_dreamer_alignment() {
        let ep = tiny();
        ep.check(Path::new("mem")).expect("valid");
        assert_eq!(ep.len(), 3);
        assert_eq!(ep.transitions(), 2);
        assert_eq!(ep.action, vec![0.0, 0.1, 0.2]);
        assert_eq!(ep.reward, vec![0.0, 1.0, 2.0]);
        assert_eq!(ep.discount, vec![1.0, 1.0, 0.0]);
        assert_eq!(ep.is_first, vec![true, false, false]);
        assert_eq!(ep.is_last, vec![false, false, true]);
        assert_eq!(ep.is_terminal, vec![false, false, true]);
        assert_eq!(ep.frame(2), &[2; 12]);
        assert_eq!(ep.state_at(1), Some(&[0.6][..]));
        assert_eq!(ep.episode_return(), 3.0);
    }

    #[test]
    fn check_rejects_broken_flags() {
        let mut ep = tiny();
        ep.is_first[0] = false;
        let err = ep.check(Path::new("x.npz")).expect_err("is_first");
        assert!(err.to_string().contains("is_first[0]"), "{err}");
        let mut ep = tiny();
        ep.is_last[2] = false;
        assert!(ep.check(Path::new("x.npz")).is_err());
        let mut ep = tiny();
        ep.reward[1] = f32::NAN;
        let err = ep.check(Path::new("x.npz")).expect_err("nan");
        assert!(err.to_string().contains("`reward` entry 1"), "{err}");
    }
}
