//! The seed tree: one master seed, named independent random streams.
//!
//! Every random draw in lodac comes from a stream that is addressed by a path of names below one master
//! seed, e.g. `seeds.child("world_model").child("sampler")`. A child's 256-bit key is
//! `SHA-256(parent_key || len(name) as u64 LE || name)`, and its generator is `ChaCha8Rng::from_seed(key)`.
//! So:
//! - streams are independent of the order in which they are created (adding a new consumer does not shift
//!   the numbers any other consumer sees, which a single shared RNG would do);
//! - the values are portable and stable across releases: SHA-256 and ChaCha8 are fixed algorithms, unlike
//!   `StdRng`, which rand documents as non-portable. A golden test pins the first outputs of a few paths;
//!   changing this derivation changes every published number and must be treated as such.
//!
//! The tree records every path that asked for a generator, so a run directory can write them all to
//! `seeds.json` (see [`SeedTree::used_streams`]).

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use rand::SeedableRng;
use rand::rngs::ChaCha8Rng;
use sha2::{Digest, Sha256};

/// A node of the seed tree: a path of names under a master seed, with its derived key.
#[derive(Clone, Debug)]
pub struct SeedTree {
    master: u64,
    path: String,
    key: [u8; 32],
    used: Arc<Mutex<BTreeMap<String, String>>>,
}

impl SeedTree {
    /// The root of the tree for a master seed.
    pub fn new(master: u64) -> Self {
        let mut hasher = Sha256::new();
        hasher.update(b"lodac-seed-tree-v1");
        hasher.update(master.to_le_bytes());
        Self {
            master,
            path: String::new(),
            key: hasher.finalize().into(),
            used: Arc::new(Mutex::new(BTreeMap::new())),
        }
    }

    /// The master seed this tree grows from.
    pub fn master(&self) -> u64 {
        self.master
    }

    /// The `/`-separated path of this node (empty for the root).
    pub fn path(&self) -> &str {
        &self.path
    }

    /// A named child stream, independent of its siblings and of its parent.
    pub fn child(&self, name: &str) -> Self {
        let mut hasher = Sha256::new();
        hasher.update(self.key);
        hasher.update((name.len() as u64).to_le_bytes());
        hasher.update(name.as_bytes());
        let path = if self.path.is_empty() {
            name.to_string()
        } else {
            format!("{}/{}", self.path, name)
        };
        Self {
            master: self.master,
            path,
            key: hasher.finalize().into(),
            used: Arc::clone(&self.used),
        }
    }

    /// A numbered child, e.g. one per evaluation episode: `child(&index.to_string())`.
    pub fn index(&self, index: u64) -> Self {
        self.child(&index.to_string())
    }

    /// The generator of this node. Each call returns a fresh generator at the start of the same stream.
    pub fn rng(&self) -> ChaCha8Rng {
        self.record();
        ChaCha8Rng::from_seed(self.key)
    }

    /// A 64-bit seed derived from this node, for APIs that take a `u64` (e.g. an environment's reset).
    pub fn seed_u64(&self) -> u64 {
        self.record();
        let mut bytes = [0u8; 8];
        bytes.copy_from_slice(&self.key[..8]);
        u64::from_le_bytes(bytes)
    }

    /// Every path that asked for a generator or a seed so far, with the first 16 hex digits of its key.
    pub fn used_streams(&self) -> BTreeMap<String, String> {
        self.used.lock().map(|map| map.clone()).unwrap_or_default()
    }

    fn record(&self) {
        let hex: String = self.key[..8].iter().map(|b| format!("{b:02x}")).collect();
        if let Ok(mut map) = self.used.lock() {
            map.insert(self.path.clone(), hex);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    fn first(tree: &SeedTree) -> [u64; 3] {
        let mut rng = tree.rng();
        [rng.next_u64(), rng.next_u64(), rng.next_u64()]
    }

    /// Pins the derivation. If this fails, every seeded number in the project changed.
    #[test]
    fn golden_values_are_stable() {
        let root = SeedTree::new(0);
        let expected = golden();
        assert_eq!(first(&root), expected[0], "root");
        assert_eq!(
            first(&root.child("world_model")),
            expected[1],
            "world_model"
        );
        assert_eq!(
            first(&root.child("world_model").child("sampler")),
            expected[2],
            "world_model/sampler"
        );
        assert_eq!(
            first(&SeedTree::new(42).child("eval").index(7)),
            expected[3],
            "42: eval/7"
        );
        assert_eq!(root.child("env").seed_u64(), expected[4][0], "env seed_u64");
    }

    /// Outputs pinned when the derivation was written (ChaCha8 from rand 0.10 / chacha20 0.10). The
    /// `seed_u64` value (the first 8 key bytes) was checked independently with Python's `hashlib`:
    /// `sha256(sha256(b"lodac-seed-tree-v1" + pack("<Q", 0)) + pack("<Q", 3) + b"env")[:8]` as LE u64.
    fn golden() -> [[u64; 3]; 5] {
        [
            [0xade1e496ef8dc831, 0xe61199d3a8b154e8, 0x9398b57110029696],
            [0x6edb40515a7ba5cf, 0x00bb580a9bd57f98, 0x8ac34908edfcac47],
            [0xea8bbef8de84803f, 0xe92ed208d2c37bd4, 0x1d190cfb3b27579a],
            [0x943f7525bfb2be38, 0x7bdbe86036da939f, 0x892a9243eb617d18],
            [0x16ec937b6de3cfbe, 0, 0],
        ]
    }

    /// The key derivation for a nested numbered path, checked against Python's `hashlib`.
    #[test]
    fn key_derivation_matches_python_hashlib() {
        assert_eq!(
            SeedTree::new(42).child("eval").index(7).seed_u64(),
            0xc4a20d562b747c78
        );
    }

    #[test]
    fn siblings_and_parent_differ() {
        let root = SeedTree::new(7);
        let a = first(&root.child("a"));
        let b = first(&root.child("b"));
        assert_ne!(a, b);
        assert_ne!(a, first(&root));
        // "a" then "b" is not the same path as "ab" (the name length is hashed).
        assert_ne!(first(&root.child("a").child("b")), first(&root.child("ab")));
    }

    #[test]
    fn siblings_are_statistically_independent() {
        // Correlation of uniform draws of two sibling streams over many samples is ~ N(0, 1/n).
        let root = SeedTree::new(3);
        let (mut x, mut y) = (root.child("x").rng(), root.child("y").rng());
        let n = 20_000;
        let (mut sxy, mut sx, mut sy, mut sxx, mut syy) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for _ in 0..n {
            let a = (x.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
            let b = (y.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
            sxy += a * b;
            sx += a;
            sy += b;
            sxx += a * a;
            syy += b * b;
        }
        let n = n as f64;
        let cov = sxy / n - (sx / n) * (sy / n);
        let corr =
            cov / ((sxx / n - (sx / n).powi(2)).sqrt() * (syy / n - (sy / n).powi(2)).sqrt());
        assert!(corr.abs() < 4.0 / n.sqrt(), "correlation {corr}");
    }

    #[test]
    fn same_path_same_stream_and_recorded() {
        let root = SeedTree::new(11);
        assert_eq!(
            first(&root.child("p").child("q")),
            first(&root.child("p").child("q"))
        );
        let used = root.used_streams();
        assert!(used.contains_key("p/q"), "{used:?}");
    }
}
