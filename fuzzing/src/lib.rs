//! The fuzz targets: one function a decoder of outside input (a file, the network, the bus),
//! each taking arbitrary bytes and asserting that decoder's own properties, not only that it
//! returns. A broken property panics, which the fuzzer reports as a crash.
//!
//! The same functions run three ways: under libFuzzer (`fuzz/`, `scripts/fuzz`, nightly), over
//! the committed corpora in `corpus/<target>/` by `cargo test` (stable, in CI), and on one
//! input by `cargo run -p hexapod-fuzzing -- TARGET FILE` to reproduce a crash.

pub mod inputs;
pub mod targets;

/// A target: its name (the corpus folder and the cargo-fuzz binary) and its function.
pub struct Target {
    pub name: &'static str,
    pub run: fn(&[u8]),
}

/// Every target.
pub const TARGETS: &[Target] = &[
    Target {
        name: "messages",
        run: targets::messages,
    },
    Target {
        name: "asc",
        run: targets::asc,
    },
    Target {
        name: "can_burst",
        run: targets::can_burst,
    },
    Target {
        name: "can_bus",
        run: targets::can_bus,
    },
    Target {
        name: "servo_plan",
        run: targets::servo_plan,
    },
    Target {
        name: "servo_loop",
        run: targets::servo_loop,
    },
    Target {
        name: "config",
        run: targets::config,
    },
    Target {
        name: "recording",
        run: targets::recording,
    },
];

/// The target called `name`.
pub fn target(name: &str) -> Option<&'static Target> {
    TARGETS.iter().find(|t| t.name == name)
}
