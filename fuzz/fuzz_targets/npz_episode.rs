//! `lodac_data::read_episode` on arbitrary bytes: the zip container, each npy header and the arrays
//! (dtype, shape, length, the keys an episode needs). It must return an error, never panic, and
//! never allocate more than the input can hold (run with `-malloc_limit_mb`).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // The reader takes a path, as every caller does: write the bytes to this process's own file.
    let path = std::env::temp_dir().join(format!("lodac-fuzz-{}.npz", std::process::id()));
    std::fs::write(&path, data).expect("write the fuzz input");
    if let Ok(episode) = lodac_data::read_episode(&path) {
        // What readers of a loaded episode do: every accessor must hold for every row.
        for t in 0..episode.len() {
            let _ = (episode.frame(t), episode.action_at(t), episode.state_at(t));
        }
        let _ = (
            episode.episode_return(),
            episode.transitions(),
            episode.memory_bytes(),
        );
    }
});
