//! The replay buffer of transitions (SAC's states, the latent agents' `B_latent` and `B_synthetic`),
//! with a compact on-disk form.

use std::io::{BufWriter, Read, Write};
use std::path::Path;

use rand::RngExt;
use rand::rngs::ChaCha8Rng;

/// A ring buffer of `(obs, action, reward, next_obs, terminal)` transitions, stored as flat f32 arrays.
///
/// `terminal` is 1 only when the episode ended in a terminal state; a time-limit truncation stores 0, so
/// the critic bootstraps through it (Pardo et al. 2018; the SB3 buffer CleanRL uses does the same with
/// `handle_timeout_termination`).
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayBuffer {
    obs_dim: usize,
    action_dim: usize,
    capacity: usize,
    /// Next slot to write.
    pos: usize,
    obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
    terminals: Vec<f32>,
}

/// Host arrays of a sampled batch, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct HostBatch {
    /// `[batch, obs_dim]`.
    pub obs: Vec<f32>,
    /// `[batch, action_dim]`.
    pub actions: Vec<f32>,
    /// `[batch]`.
    pub rewards: Vec<f32>,
    /// `[batch, obs_dim]`.
    pub next_obs: Vec<f32>,
    /// `[batch]`, 1 for a terminal transition.
    pub terminals: Vec<f32>,
}

impl HostBatch {
    /// This batch's rows followed by `other`'s (the offline agents' real + synthetic batches).
    pub fn concat(&self, other: &HostBatch) -> HostBatch {
        let cat = |a: &[f32], b: &[f32]| [a, b].concat();
        HostBatch {
            obs: cat(&self.obs, &other.obs),
            actions: cat(&self.actions, &other.actions),
            rewards: cat(&self.rewards, &other.rewards),
            next_obs: cat(&self.next_obs, &other.next_obs),
            terminals: cat(&self.terminals, &other.terminals),
        }
    }
}

impl ReplayBuffer {
    /// An empty buffer. Memory is allocated as transitions arrive, up to `capacity`.
    pub fn new(obs_dim: usize, action_dim: usize, capacity: usize) -> Self {
        Self {
            obs_dim,
            action_dim,
            capacity: capacity.max(1),
            pos: 0,
            obs: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            next_obs: Vec::new(),
            terminals: Vec::new(),
        }
    }

    /// Stored transitions.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Capacity.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// The slot the next transition goes to.
    pub fn position(&self) -> usize {
        self.pos
    }

    /// `(obs_dim, action_dim)`.
    pub fn dims(&self) -> (usize, usize) {
        (self.obs_dim, self.action_dim)
    }

    /// Add a transition (overwriting the oldest when full).
    pub fn push(
        &mut self,
        obs: &[f32],
        action: &[f32],
        reward: f32,
        next_obs: &[f32],
        terminal: bool,
    ) {
        debug_assert_eq!(obs.len(), self.obs_dim);
        debug_assert_eq!(action.len(), self.action_dim);
        let t = if terminal { 1.0 } else { 0.0 };
        if self.len() < self.capacity {
            self.obs.extend_from_slice(obs);
            self.actions.extend_from_slice(action);
            self.rewards.push(reward);
            self.next_obs.extend_from_slice(next_obs);
            self.terminals.push(t);
        } else {
            let (o, a, i) = (self.obs_dim, self.action_dim, self.pos);
            self.obs[i * o..(i + 1) * o].copy_from_slice(obs);
            self.actions[i * a..(i + 1) * a].copy_from_slice(action);
            self.rewards[i] = reward;
            self.next_obs[i * o..(i + 1) * o].copy_from_slice(next_obs);
            self.terminals[i] = t;
        }
        self.pos = (self.pos + 1) % self.capacity;
    }

    /// Every stored transition, in slot order (a copy).
    pub fn rows(&self) -> HostBatch {
        HostBatch {
            obs: self.obs.clone(),
            actions: self.actions.clone(),
            rewards: self.rewards.clone(),
            next_obs: self.next_obs.clone(),
            terminals: self.terminals.clone(),
        }
    }

    /// `batch` transitions drawn uniformly with replacement (as SB3's buffer in CleanRL).
    ///
    /// # Panics
    /// If the buffer is empty.
    pub fn sample(&self, batch: usize, rng: &mut ChaCha8Rng) -> HostBatch {
        assert!(!self.is_empty(), "sampling an empty replay buffer");
        let n = self.len();
        let (o, a) = (self.obs_dim, self.action_dim);
        let mut out = HostBatch {
            obs: Vec::with_capacity(batch * o),
            actions: Vec::with_capacity(batch * a),
            rewards: Vec::with_capacity(batch),
            next_obs: Vec::with_capacity(batch * o),
            terminals: Vec::with_capacity(batch),
        };
        for _ in 0..batch {
            let i = rng.random_range(0..n);
            out.obs.extend_from_slice(&self.obs[i * o..(i + 1) * o]);
            out.actions
                .extend_from_slice(&self.actions[i * a..(i + 1) * a]);
            out.rewards.push(self.rewards[i]);
            out.next_obs
                .extend_from_slice(&self.next_obs[i * o..(i + 1) * o]);
            out.terminals.push(self.terminals[i]);
        }
        out
    }

    /// Bytes [`save`](Self::save) writes.
    pub fn file_len(&self) -> u64 {
        (self.obs.len()
            + self.actions.len()
            + self.rewards.len()
            + self.next_obs.len()
            + self.terminals.len()) as u64
            * 4
    }

    /// Write the stored transitions atomically as raw little-endian f32, no header: `obs [n, obs_dim]`,
    /// `actions [n, action_dim]`, `rewards [n]`, `next_obs [n, obs_dim]`, `terminals [n]`, one after the
    /// other, rows in slot order (slot `position()` is the oldest once the buffer is full). `n`, the dims,
    /// capacity and position are kept by the caller (the resumable checkpoint's state JSON).
    pub fn save(&self, path: &Path) -> std::io::Result<()> {
        lodac_core::fs::atomic_write_with(path, |file| {
            let mut w = BufWriter::with_capacity(1 << 20, file);
            for part in [
                &self.obs,
                &self.actions,
                &self.rewards,
                &self.next_obs,
                &self.terminals,
            ] {
                for x in part.iter() {
                    w.write_all(&x.to_le_bytes())?;
                }
            }
            w.flush()
        })
    }

    /// Read a file written by [`save`](Self::save) for a buffer of `len` transitions.
    ///
    /// # Errors
    /// `InvalidData`, naming the file, if its size is not that of `len` transitions of these dims
    /// (truncated, or from another run), if `len` or `pos` do not fit `capacity`, or if a stored value
    /// is NaN or infinite (a corrupted file, or one saved by a run that had already diverged).
    pub fn load(
        path: &Path,
        obs_dim: usize,
        action_dim: usize,
        capacity: usize,
        len: usize,
        pos: usize,
    ) -> std::io::Result<Self> {
        let invalid = |message: String| {
            std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("{}: {message}", path.display()),
            )
        };
        let mut b = Self::new(obs_dim, action_dim, capacity);
        // Checked: `len` and the dims come from a state file that may itself be corrupt.
        let expected = obs_dim
            .checked_mul(2)
            .and_then(|x| x.checked_add(action_dim + 2))
            .and_then(|row| row.checked_mul(len))
            .and_then(|floats| floats.checked_mul(4))
            .map(|bytes| bytes as u64);
        let actual = std::fs::metadata(path)?.len();
        if expected != Some(actual) || len > b.capacity || pos >= b.capacity {
            let expected = expected.map_or("more than 2^64".to_string(), |e| e.to_string());
            return Err(invalid(format!(
                "{actual} bytes, expected {expected} for {len} transitions (obs {obs_dim}, action \
                 {action_dim}, capacity {capacity}, position {pos}); truncated or from another run?"
            )));
        }
        let mut file = std::io::BufReader::with_capacity(1 << 20, std::fs::File::open(path)?);
        let mut read = |part: &str, n: usize| -> std::io::Result<Vec<f32>> {
            let mut bytes = vec![0u8; n * 4];
            file.read_exact(&mut bytes)?;
            let values: Vec<f32> = bytes
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            match values.iter().position(|v| !v.is_finite()) {
                Some(i) => Err(invalid(format!(
                    "`{part}` value {i} is {}: the file is corrupt, or the run that wrote it had \
                     already diverged",
                    values[i]
                ))),
                None => Ok(values),
            }
        };
        b.obs = read("obs", len * obs_dim)?;
        b.actions = read("actions", len * action_dim)?;
        b.rewards = read("rewards", len)?;
        b.next_obs = read("next_obs", len * obs_dim)?;
        b.terminals = read("terminals", len)?;
        b.pos = pos;
        Ok(b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ring_overwrites_oldest_and_file_round_trips() {
        let mut b = ReplayBuffer::new(2, 1, 3);
        for i in 0..5 {
            let x = i as f32;
            b.push(&[x, -x], &[x / 10.0], x, &[x + 1.0, 0.0], i == 4);
        }
        assert_eq!(b.len(), 3);
        assert_eq!(b.position(), 2);
        assert_eq!(b.rewards, [3.0, 4.0, 2.0]);
        assert_eq!(b.terminals, [0.0, 1.0, 0.0]);
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("replay.f32");
        b.save(&path).expect("save");
        assert_eq!(std::fs::metadata(&path).expect("meta").len(), b.file_len());
        let c = ReplayBuffer::load(&path, 2, 1, 3, 3, 2).expect("load");
        assert_eq!(b, c);
        let err = ReplayBuffer::load(&path, 2, 1, 3, 2, 2).expect_err("wrong len");
        assert!(err.to_string().contains("expected"), "{err}");
        let mut rng = lodac_core::SeedTree::new(0).child("r").rng();
        let s = b.sample(7, &mut rng);
        assert_eq!(s.obs.len(), 14);
        assert!(s.rewards.iter().all(|r| [2.0, 3.0, 4.0].contains(r)));
    }
}
