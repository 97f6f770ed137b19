//! The Zenoh side of `hexapod record` and `hexapod replay` (and `hexapod sim --record`): samples
//! in from subscribers into a [`Recorder`], recorded samples out with their original timing.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::Args;
use hexapod_model::config::{load_file, RecordConfig, RECORD_FILE};
use hexapod_model::keys::Process;
use hexapod_node::clock::wall_now_ns;
use hexapod_node::SessionArgs;
use tokio::sync::{mpsc, watch};
use zenoh::bytes::Encoding;

use hexapod_recording::record::{read_file, read_samples, RateLimits, RecordStats, Recorder};
use hexapod_recording::views::Views;

#[derive(Debug, Args)]
pub struct RecordArgs {
    /// The MCAP file to write.
    #[arg(short = 'o', long = "output", required_unless_present = "recover")]
    pub output: Option<PathBuf>,
    /// Instead of recording: rewrite a recording cut short (a recorder killed, a power cut)
    /// as a whole file, everything up to its last flushed chunk.
    #[arg(long, num_args = 2, value_names = ["IN", "OUT"], conflicts_with = "output")]
    pub recover: Option<Vec<PathBuf>>,
    /// Key expressions to record.
    #[arg(default_value = "hexapod/**")]
    pub keys: Vec<String>,
    /// Keep every message, whatever record.toml's rate limits say.
    #[arg(long)]
    pub every_message: bool,
    #[command(flatten)]
    pub session: SessionArgs,
}

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The MCAP file to play.
    pub input: PathBuf,
    /// Playback speed: 2 plays twice as fast as recorded.
    #[arg(long, default_value_t = 1.0)]
    pub rate: f64,
    #[command(flatten)]
    pub session: SessionArgs,
}

/// A sample as it arrives: key, encoding, payload, receipt time.
type Incoming = (String, String, Vec<u8>, u64);

/// Record the samples on `keys` that `limits` keeps into `path` until `stop` turns true;
/// progress on stderr every few seconds when `progress` is set.
pub async fn record_until(
    session: &zenoh::Session,
    keys: &[String],
    path: &Path,
    (views, limits): (Views, RateLimits),
    mut stop: watch::Receiver<bool>,
    progress: bool,
) -> Result<RecordStats> {
    let mut recorder = Recorder::create(path, views)?.with_rate_limits(limits);
    let (tx, mut rx) = mpsc::unbounded_channel::<Incoming>();
    let mut subscribers = Vec::new();
    for key in keys {
        let tx = tx.clone();
        let subscriber = session
            .declare_subscriber(key.as_str())
            .callback(move |sample| {
                let _ = tx.send((
                    sample.key_expr().to_string(),
                    sample.encoding().to_string(),
                    sample.payload().to_bytes().into_owned(),
                    wall_now_ns(),
                ));
            })
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?;
        subscribers.push(subscriber);
    }
    drop(tx);
    let mut report = tokio::time::interval(Duration::from_secs(5));
    // Chunks are cut by the clock too, so that no second is held back when samples pause.
    let mut cut = tokio::time::interval(Duration::from_millis(250));
    let started = Instant::now();
    loop {
        tokio::select! {
            _ = cut.tick() => recorder.cut_if_due(wall_now_ns())?,
            sample = rx.recv() => {
                let Some((key, encoding, payload, t)) = sample else { break };
                recorder.record(&key, &encoding, &payload, t)?;
            }
            _ = report.tick(), if progress => {
                let s = recorder.stats;
                eprintln!(
                    "record: {:.0} s, {} messages, {:.1} MB on {} channels, {} left out by the rate limits",
                    started.elapsed().as_secs_f64(),
                    s.messages,
                    s.bytes as f64 / 1e6,
                    s.channels,
                    s.left_out
                );
            }
            changed = stop.changed() => {
                if changed.is_err() || *stop.borrow() {
                    break;
                }
            }
        }
    }
    drop(subscribers);
    // What already arrived still goes in.
    while let Ok((key, encoding, payload, t)) = rx.try_recv() {
        recorder.record(&key, &encoding, &payload, t)?;
    }
    recorder
        .finish()
        .with_context(|| format!("{}: finishing the recording", path.display()))
}

/// `hexapod record --recover IN OUT`.
fn recover(input: &Path, output: &Path) -> Result<()> {
    let bytes = read_file(input)?;
    let file = std::fs::File::create(output)
        .with_context(|| format!("{}: cannot create", output.display()))?;
    let recovered =
        hexapod_recording::record::recover(&bytes, input, std::io::BufWriter::new(file))?;
    eprintln!(
        "record: recovered {} messages from {} into {}{}",
        recovered.messages,
        input.display(),
        output.display(),
        recovered
            .damaged
            .map(|d| format!(" (the rest is torn: {d})"))
            .unwrap_or_default()
    );
    Ok(())
}

/// `hexapod record`: until SIGINT or SIGTERM.
pub fn record(config_dir: &Path, views: Views, args: &RecordArgs) -> Result<()> {
    if let Some([input, output]) = args.recover.as_deref() {
        return recover(input, output);
    }
    let output = args
        .output
        .as_deref()
        .context("give --output FILE (or --recover IN OUT)")?;
    let limits = match args.every_message {
        true => RateLimits::default(),
        false => {
            let path = config_dir.join(RECORD_FILE);
            let config: RecordConfig = load_file(&path).map_err(anyhow::Error::new)?;
            RateLimits::from_config(&config)
        }
    };
    let runtime = crate::runtime()?;
    runtime.block_on(async {
        let session = args
            .session
            .open_as(config_dir, Process::Recorder.name())
            .await?;
        let (stop_tx, stop_rx) = watch::channel(false);
        tokio::spawn(async move {
            let mut terminate =
                tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
                    .expect("a SIGTERM handler");
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = terminate.recv() => {}
            }
            let _ = stop_tx.send(true);
        });
        eprintln!(
            "record: {} into {} (SIGINT or SIGTERM finishes the file)",
            args.keys.join(" "),
            output.display()
        );
        let stats = record_until(
            &session,
            &args.keys,
            output,
            (views, limits),
            stop_rx,
            true,
        )
        .await?;
        eprintln!(
            "record: wrote {} messages ({:.1} MB) on {} channels to {}; {} left out by the rate limits",
            stats.messages,
            stats.bytes as f64 / 1e6,
            stats.channels,
            output.display(),
            stats.left_out
        );
        session.close().await.map_err(anyhow::Error::msg)?;
        Ok(())
    })
}

/// `hexapod replay`: publish the recorded samples with their original spacing divided by the
/// rate.
pub fn replay(config_dir: &Path, args: &ReplayArgs) -> Result<()> {
    if !(args.rate.is_finite() && args.rate > 0.0) {
        bail!("--rate must be a positive number, not {}", args.rate);
    }
    let bytes = read_file(&args.input)?;
    let samples = read_samples(&bytes, &args.input)?;
    let runtime = crate::runtime()?;
    runtime.block_on(async {
        let session = args.session.open(config_dir).await?;
        let t0 = samples[0].log_time_ns;
        let span_s = (samples[samples.len() - 1].log_time_ns - t0) as f64 / 1e9;
        eprintln!(
            "replay: {} samples over {:.1} s at rate {}",
            samples.len(),
            span_s,
            args.rate
        );
        let start = tokio::time::Instant::now();
        for sample in &samples {
            let offset_s = (sample.log_time_ns - t0) as f64 / 1e9 / args.rate;
            tokio::time::sleep_until(start + Duration::from_secs_f64(offset_s)).await;
            session
                .put(sample.topic.as_str(), sample.payload.to_vec())
                .encoding(Encoding::from(sample.encoding.as_str()))
                .await
                .map_err(|e| anyhow::anyhow!("publishing {}: {e}", sample.topic))?;
        }
        session.close().await.map_err(anyhow::Error::msg)?;
        Ok(())
    })
}
