//! `lodac_data::Manifest::read` on arbitrary bytes: JSON syntax, the field types and the format
//! version. It must return an error, never panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = std::env::temp_dir().join(format!("lodac-fuzz-{}.json", std::process::id()));
    std::fs::write(&path, data).expect("write the fuzz input");
    if let Ok(manifest) = lodac_data::Manifest::read(&path) {
        let _ = manifest.to_json();
    }
});
