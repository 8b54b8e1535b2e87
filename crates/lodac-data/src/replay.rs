//! The replay buffer of transitions (SAC's states, the latent agents' `B_latent` and `B_synthetic`),
//! with a compact on-disk form.

use std::io::{BufWriter, Read, Write};
use std::path::Path;

use rand::RngExt;
use rand::rngs::ChaCha8Rng;
use serde::{Deserialize, Serialize};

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
    /// (truncated, or from another run; sizes past 2^64 bytes included), if `len` or `pos` do not fit
    /// `capacity` (a ring that is not full has its next slot at `len`), or if a stored value is NaN or
    /// infinite (a corrupted file, or one saved by a run that had already diverged). Nothing is
    /// allocated before the size check, so the numbers cannot make it allocate more than the file
    /// holds. An I/O error also names the file.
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
            .and_then(|x| x.checked_add(action_dim))
            .and_then(|x| x.checked_add(2))
            .and_then(|row| row.checked_mul(len))
            .and_then(|floats| floats.checked_mul(4))
            .and_then(|bytes| u64::try_from(bytes).ok());
        let named =
            |e: std::io::Error| std::io::Error::new(e.kind(), format!("{}: {e}", path.display()));
        let actual = std::fs::metadata(path).map_err(named)?.len();
        // Until the ring is full, the next slot is the count (`push`); a position elsewhere is a
        // corrupt state.
        let ring_ok = len == b.capacity || pos == len;
        if expected != Some(actual) || len > b.capacity || pos >= b.capacity || !ring_ok {
            let expected = expected.map_or("more than 2^64".to_string(), |e| e.to_string());
            return Err(invalid(format!(
                "{actual} bytes, expected {expected} for {len} transitions (obs {obs_dim}, action \
                 {action_dim}, capacity {capacity}, position {pos}); truncated or from another run?"
            )));
        }
        let file = std::fs::File::open(path).map_err(named)?;
        let mut file = std::io::BufReader::with_capacity(1 << 20, file);
        let mut read = |part: &str, n: usize| -> std::io::Result<Vec<f32>> {
            // `n * 4` bytes of the file, whose size was checked above: never more than it holds.
            let mut bytes = vec![0u8; n * 4];
            file.read_exact(&mut bytes).map_err(named)?;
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

/// The geometry of `B_latent`'s file, stored beside it as JSON (an offline agent run's
/// `latent/b_latent.json` next to `latent/b_latent.f32`): the buffer holds exactly `transitions`
/// transitions (its capacity, and the ring is full, so the next slot is 0).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LatentGeometry {
    /// Stored transitions.
    pub transitions: usize,
    /// Feature (observation) size of each row.
    pub feat_dim: usize,
    /// Action size of each row.
    pub action_dim: usize,
}

impl LatentGeometry {
    /// Read a geometry file written by [`write`](Self::write).
    ///
    /// # Errors
    /// The I/O error, or `InvalidData` if it is not this JSON object; both name the file.
    pub fn read(path: &Path) -> std::io::Result<Self> {
        let named =
            |e: std::io::Error| std::io::Error::new(e.kind(), format!("{}: {e}", path.display()));
        let text = std::fs::read(path).map_err(named)?;
        serde_json::from_slice(&text).map_err(|e| {
            std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("{}: not a B_latent geometry ({e})", path.display()),
            )
        })
    }

    /// Write as pretty JSON, atomically.
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(self).map_err(std::io::Error::other)?;
        lodac_core::fs::atomic_write(path, text)
    }

    /// Read the buffer file `file` this geometry describes, checking that its rows have the sizes the
    /// caller expects (`feat_dim`, `action_dim`: the world model's and the dataset's).
    ///
    /// # Errors
    /// `InvalidData` naming `meta` (the geometry's file, for the message) if the sizes differ, or
    /// [`ReplayBuffer::load`]'s errors, naming `file`.
    pub fn load_buffer(
        &self,
        meta: &Path,
        file: &Path,
        feat_dim: usize,
        action_dim: usize,
    ) -> std::io::Result<ReplayBuffer> {
        if (self.feat_dim, self.action_dim) != (feat_dim, action_dim) {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!(
                    "{}: features {} / actions {} do not match the world model ({feat_dim}) and \
                     dataset ({action_dim})",
                    meta.display(),
                    self.feat_dim,
                    self.action_dim
                ),
            ));
        }
        let n = self.transitions;
        ReplayBuffer::load(file, feat_dim, action_dim, n.max(1), n, n % n.max(1))
    }
}

impl ReplayBuffer {
    /// Read a buffer saved with a [`LatentGeometry`] beside it (`B_latent`): the geometry from `meta`,
    /// the transitions from `file`, whose rows must have `feat_dim` features and `action_dim` actions.
    ///
    /// # Errors
    /// Those of [`LatentGeometry::read`] and [`LatentGeometry::load_buffer`]; each names its file.
    pub fn load_with_geometry(
        meta: &Path,
        file: &Path,
        feat_dim: usize,
        action_dim: usize,
    ) -> std::io::Result<Self> {
        LatentGeometry::read(meta)?.load_buffer(meta, file, feat_dim, action_dim)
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
