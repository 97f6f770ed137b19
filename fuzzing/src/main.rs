//! Runs one target on files, as the fuzzer would: `cargo run -p hexapod-fuzzing -- TARGET
//! FILE...` reproduces a crash on stable with a readable panic.

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let names: Vec<&str> = hexapod_fuzzing::TARGETS.iter().map(|t| t.name).collect();
    let Some(target) = args.first().and_then(|n| hexapod_fuzzing::target(n)) else {
        eprintln!(
            "usage: hexapod-fuzzing TARGET FILE...; targets: {}",
            names.join(", ")
        );
        std::process::exit(2);
    };
    for file in &args[1..] {
        let data = match std::fs::read(file) {
            Ok(data) => data,
            Err(e) => {
                eprintln!("{file}: {e}");
                std::process::exit(2);
            }
        };
        (target.run)(&data);
        println!("{file}: {} kept its properties", target.name);
    }
}
