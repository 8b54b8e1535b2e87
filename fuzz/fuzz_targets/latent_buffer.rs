//! An offline agent run's latent buffer files on arbitrary bytes, read by the functions the run
//! uses: `latent/b_latent.json` with `latent/b_latent.f32` (`ReplayBuffer::load_with_geometry`, as
//! `lodac_algos`' `latent()` on resume), and a `checkpoints/synthetic-NNNNNN.f32` file with its
//! geometry (dims, capacity, count, position) taken from the input (`ReplayBuffer::load`, as the
//! agent's resume path with the checkpoint's `synthetic_len`/`synthetic_pos`). It must return an
//! error naming the file, never panic, never allocate more than the input can hold (run with
//! `-malloc_limit_mb`), and a loaded buffer must save back to the very bytes it was read from.
//!
//! Input layout, by the low bits of the first byte `m`:
//! - `m & 1 == 0`: `[m][feat u8][action u8][json length u16 LE][json][f32 file]`; with `m & 2`
//!   the expected sizes are the geometry's own (so the buffer file is what gets read), otherwise
//!   the two bytes.
//! - `m & 1 == 1`: `[m][feat][action][capacity][len][pos][f32 file]`, each of the five numbers one
//!   byte if `m & 4`, else a u64 LE.
#![no_main]

use std::path::{Path, PathBuf};

use libfuzzer_sys::fuzz_target;
use lodac_data::{LatentGeometry, ReplayBuffer};

fn temp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("lodac-fuzz-{}-{name}", std::process::id()))
}

/// What a training does with a loaded buffer: sample it, read its rows, add a transition, and save
/// it; `bytes` is the file it was read from.
fn use_buffer(mut b: ReplayBuffer, file: &Path, bytes: &[u8]) {
    let (obs, act) = b.dims();
    assert_eq!(b.file_len(), bytes.len() as u64, "a loaded buffer's size");
    let resaved = temp("resaved.f32");
    b.save(&resaved).expect("save a loaded buffer");
    assert_eq!(
        std::fs::read(&resaved).expect("read it back"),
        bytes,
        "{} saved back differs",
        file.display()
    );
    let _ = b.rows();
    if !b.is_empty() {
        let mut rng = lodac_core::SeedTree::new(0).rng();
        let batch = b.sample(3, &mut rng);
        assert_eq!(batch.obs.len(), 3 * obs);
    }
    // Dims are bounded by the file only when it holds a transition; a huge row would be the
    // caller's allocation, not the reader's.
    if obs + act <= 4096 {
        b.push(
            &vec![0.5; obs],
            &vec![0.25; act],
            1.0,
            &vec![0.5; obs],
            true,
        );
        assert!(b.len() <= b.capacity() && b.position() < b.capacity());
    }
}

fn split_u16(data: &[u8]) -> Option<(usize, &[u8])> {
    let (n, rest) = data.split_first_chunk::<2>()?;
    Some((usize::from(u16::from_le_bytes(*n)), rest))
}

fn numbers(data: &[u8], small: bool) -> Option<([usize; 5], &[u8])> {
    let mut out = [0usize; 5];
    let mut rest = data;
    for x in &mut out {
        if small {
            let (b, r) = rest.split_first()?;
            *x = usize::from(*b);
            rest = r;
        } else {
            let (b, r) = rest.split_first_chunk::<8>()?;
            *x = usize::try_from(u64::from_le_bytes(*b)).unwrap_or(usize::MAX);
            rest = r;
        }
    }
    Some((out, rest))
}

fn check(e: &std::io::Error, file: &Path) {
    let text = e.to_string();
    let name = file
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or_default();
    assert!(
        text.contains(name),
        "an error that does not name {name}: {text}"
    );
}

fuzz_target!(|data: &[u8]| {
    let Some((&m, data)) = data.split_first() else {
        return;
    };
    if m & 1 == 0 {
        let Some(([feat, act], data)) = data.split_first_chunk::<2>() else {
            return;
        };
        let Some((json_len, data)) = split_u16(data) else {
            return;
        };
        let (json, floats) = data.split_at(json_len.min(data.len()));
        let (meta, file) = (temp("b_latent.json"), temp("b_latent.f32"));
        std::fs::write(&meta, json).expect("write the fuzz input");
        std::fs::write(&file, floats).expect("write the fuzz input");
        let loaded = if m & 2 != 0 {
            match LatentGeometry::read(&meta) {
                Ok(g) => g.load_buffer(&meta, &file, g.feat_dim, g.action_dim),
                Err(e) => Err(e),
            }
        } else {
            ReplayBuffer::load_with_geometry(&meta, &file, usize::from(*feat), usize::from(*act))
        };
        match loaded {
            Ok(b) => {
                assert_eq!(b.position(), 0, "a full B_latent's next slot");
                use_buffer(b, &file, floats);
            }
            Err(e) => {
                let text = e.to_string();
                assert!(
                    text.contains("b_latent.json") || text.contains("b_latent.f32"),
                    "an error that names neither file: {text}"
                );
            }
        }
    } else {
        let Some(([feat, act, capacity, len, pos], floats)) = numbers(data, m & 4 != 0) else {
            return;
        };
        let file = temp("synthetic-000001.f32");
        std::fs::write(&file, floats).expect("write the fuzz input");
        match ReplayBuffer::load(&file, feat, act, capacity, len, pos) {
            Ok(b) => {
                assert_eq!((b.len(), b.position(), b.dims()), (len, pos, (feat, act)));
                use_buffer(b, &file, floats);
            }
            Err(e) => check(&e, &file),
        }
    }
});
