//! Every committed input of every target's corpus (`corpus/<target>/`: the seeds, and each
//! crash the fuzzer found, kept as a regression), replayed on stable: CI keeps them fixed.

use std::path::Path;

use hexapod_fuzzing::TARGETS;

#[test]
fn every_corpus_input_keeps_its_targets_properties() {
    let root = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/corpus"));
    for target in TARGETS {
        let dir = root.join(target.name);
        let mut inputs: Vec<_> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
            .map(|entry| entry.unwrap().path())
            .collect();
        inputs.sort();
        // A target without seeds would replay nothing and pass.
        assert!(
            inputs.len() >= 3,
            "{}: {} inputs",
            target.name,
            inputs.len()
        );
        for path in inputs {
            let data = std::fs::read(&path).unwrap();
            let outcome = std::panic::catch_unwind(|| (target.run)(&data));
            assert!(
                outcome.is_ok(),
                "{} broke on {}",
                target.name,
                path.display()
            );
        }
    }
}

#[test]
fn every_target_has_a_corpus_and_a_fuzzer() {
    let root = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    for target in TARGETS {
        let fuzzer = root.join(format!("fuzz/fuzz_targets/{}.rs", target.name));
        let text = std::fs::read_to_string(&fuzzer)
            .unwrap_or_else(|e| panic!("{}: {e}", fuzzer.display()));
        assert!(
            text.contains(&format!("hexapod_fuzzing::targets::{}(", target.name)),
            "{} does not run its target",
            fuzzer.display()
        );
    }
}
