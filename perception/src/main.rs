use clap::Parser;

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> std::process::ExitCode {
    hexapod_node::process::init_tracing();
    hexapod_node::process::exit_code(
        hexapod_perception::node::run(hexapod_perception::node::Args::parse()).await,
    )
}
