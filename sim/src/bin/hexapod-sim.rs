//! `hexapod-sim`: the simulated robot's drives, world and sensors (see `hexapod_sim::node`).

use clap::Parser;

fn main() -> std::process::ExitCode {
    hexapod_node::process::init_tracing();
    hexapod_node::process::exit_code(hexapod_sim::node::main(hexapod_sim::node::Args::parse()))
}
