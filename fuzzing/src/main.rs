//! Runs one target on files, as the fuzzer would: `cargo run -p hexapod-fuzzing -- TARGET
//! FILE...` reproduces a crash on stable with a readable panic. A directory stands for every
//! file in it (a corpus the fuzzer grew, for `cargo llvm-cov run` to measure its coverage).

use std::path::{Path, PathBuf};

fn inputs(arg: &str) -> std::io::Result<Vec<PathBuf>> {
    let path = Path::new(arg);
    if !path.is_dir() {
        return Ok(vec![path.to_owned()]);
    }
    let mut files = std::fs::read_dir(path)?
        .map(|entry| entry.map(|e| e.path()))
        .collect::<std::io::Result<Vec<_>>>()?;
    files.sort();
    Ok(files)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let names: Vec<&str> = hexapod_fuzzing::TARGETS.iter().map(|t| t.name).collect();
    let Some(target) = args.first().and_then(|n| hexapod_fuzzing::target(n)) else {
        eprintln!(
            "usage: hexapod-fuzzing TARGET FILE|DIR...; targets: {}",
            names.join(", ")
        );
        std::process::exit(2);
    };
    let mut ran = 0usize;
    for arg in &args[1..] {
        let files = inputs(arg).unwrap_or_else(|e| {
            eprintln!("{arg}: {e}");
            std::process::exit(2);
        });
        let one = files.len() == 1;
        for file in files {
            let data = std::fs::read(&file).unwrap_or_else(|e| {
                eprintln!("{}: {e}", file.display());
                std::process::exit(2);
            });
            (target.run)(&data);
            ran += 1;
            if one {
                println!("{}: {} kept its properties", file.display(), target.name);
            }
        }
    }
    println!("{ran} inputs: {} kept its properties", target.name);
}
