//! The operator's commands: `hexapod goal`, `pause`, `resume` and `stop`. Each puts its message
//! on `hexapod/<id>/operator/<verb>` and waits for the servo's status to acknowledge it (the
//! command's stamp and number in `operator_ack`), putting it again meanwhile: puts are best
//! effort, and every command is idempotent.

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::Args;
use hexapod_model::config::ConfigSet;
use hexapod_model::keys::{Keys, Topic};
use hexapod_model::messages::{
    Header, Message, OperatorAck, OperatorCommand, OperatorGoal, OperatorVerb, ServoStatus, Time,
    GROUND_FRAME,
};
use hexapod_node::clock::wall_now_ns;
use hexapod_node::{decode_sample, MessagePublisher, SessionArgs};

/// Where a command goes and how long it waits.
#[derive(Debug, Args)]
pub struct OperatorArgs {
    /// Robot id in the key expressions [default: robot.toml's id].
    #[arg(long)]
    pub robot_id: Option<String>,
    /// Give up when the servo has not acknowledged the command within this many seconds.
    #[arg(long, default_value_t = 5.0)]
    pub timeout: f64,
    #[command(flatten)]
    pub session: SessionArgs,
}

#[derive(Debug, Args)]
pub struct GoalArgs {
    /// The goal X,Y (ground frame, metres).
    #[arg(value_parser = hexapod_node::process::parse_point, allow_hyphen_values = true)]
    pub goal: [f64; 2],
    /// The heading to arrive with, degrees [default: the path's own].
    #[arg(long, allow_hyphen_values = true)]
    pub heading: Option<f64>,
    #[command(flatten)]
    pub target: OperatorArgs,
}

/// `user@host`, for the acknowledgement and the robot's logs.
fn issued_by() -> String {
    let user = std::env::var("USER")
        .or_else(|_| std::env::var("LOGNAME"))
        .unwrap_or_else(|_| "operator".into());
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_string())
        .unwrap_or_default();
    format!("{user}@{host}")
}

/// Whether `ack` acknowledges the command with `header`.
pub fn acknowledges(ack: &OperatorAck, verb: OperatorVerb, header: &Header) -> bool {
    ack.verb == verb && ack.timestamp == header.timestamp && ack.seq == header.seq
}

/// `hexapod goal`.
pub fn goal(config_dir: &Path, args: &GoalArgs) -> Result<()> {
    let heading_rad = match args.heading {
        Some(d) if !d.is_finite() => bail!("--heading {d}: give a finite number of degrees"),
        other => other.map(f64::to_radians),
    };
    let goal = |header| OperatorGoal {
        header,
        goal_m: args.goal,
        heading_rad,
        issued_by: issued_by(),
    };
    goal(header()).validate().context("the goal")?;
    send(
        config_dir,
        &args.target,
        Topic::OperatorGoal,
        OperatorVerb::Goal,
        goal,
    )
}

/// `hexapod pause`, `resume`, `stop`.
pub fn command(config_dir: &Path, verb: OperatorVerb, args: &OperatorArgs) -> Result<()> {
    let topic = match verb {
        OperatorVerb::Pause => Topic::OperatorPause,
        OperatorVerb::Resume => Topic::OperatorResume,
        OperatorVerb::Stop => Topic::OperatorStop,
        OperatorVerb::Goal => bail!("a goal needs its point: hexapod goal X,Y"),
    };
    let command = |header| OperatorCommand {
        header,
        issued_by: issued_by(),
    };
    send(config_dir, args, topic, verb, command)
}

/// A command's header: the wall clock's time and this process's id, which together tell this
/// command from any other.
fn header() -> Header {
    Header::new(
        Time::from_nanos(wall_now_ns()),
        u64::from(std::process::id()),
        GROUND_FRAME,
    )
}

/// Put the message `stamped` makes, stamped once the session is open (its stamp is when the
/// command left, not when the tool started), until the servo acknowledges it.
fn send<T: Message>(
    config_dir: &Path,
    args: &OperatorArgs,
    topic: Topic,
    verb: OperatorVerb,
    stamped: impl FnOnce(Header) -> T,
) -> Result<()> {
    if !(args.timeout.is_finite() && args.timeout > 0.0) {
        bail!("--timeout must be a positive number of seconds");
    }
    let set = ConfigSet::load(config_dir).map_err(anyhow::Error::new)?;
    let keys = Keys::new(args.robot_id.as_deref().unwrap_or(&set.robot.id))?;
    crate::runtime()?.block_on(async {
        let session = args.session.open(config_dir).await?;
        let statuses = session
            .declare_subscriber(keys.topic(Topic::ServoStatus))
            .await
            .map_err(anyhow::Error::msg)?;
        let publisher = MessagePublisher::<T>::declare(&session, keys.topic(topic)).await?;
        let message = stamped(header());
        let header = message.header().clone();
        let until = Instant::now() + Duration::from_secs_f64(args.timeout);
        let mut last_put: Option<Instant> = None;
        let acknowledged = loop {
            if last_put.is_none_or(|t| t.elapsed() >= Duration::from_millis(300)) {
                publisher.put(&message).await?;
                last_put = Some(Instant::now());
            }
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break None;
            }
            let wait = left.min(Duration::from_millis(100));
            if let Ok(Ok(sample)) = tokio::time::timeout(wait, statuses.recv_async()).await {
                let Ok(status) = decode_sample::<ServoStatus>(&sample) else {
                    continue;
                };
                if status
                    .operator_ack
                    .as_ref()
                    .is_some_and(|a| acknowledges(a, verb, &header))
                {
                    break Some(status);
                }
            }
        };
        session.close().await.map_err(anyhow::Error::msg)?;
        match acknowledged {
            Some(status) => {
                let fault = status.fault.map(|f| format!("; {f}")).unwrap_or_default();
                println!(
                    "{}: acknowledged by the servo of {} ({}{fault})",
                    keys.topic(topic),
                    keys.robot_id(),
                    if status.paused { "paused" } else { "walking" }
                );
                Ok(())
            }
            None => bail!(
                "{}: no acknowledgement from the servo of {} within {} s (is the stack up, and \
                 this operator allowed to put there?)",
                keys.topic(topic),
                keys.robot_id(),
                args.timeout
            ),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_acknowledgement_is_of_one_command_only() {
        let header = Header::new(Time::from_nanos(5_000_000_007), 42, GROUND_FRAME);
        let ack = OperatorAck {
            verb: OperatorVerb::Pause,
            issued_by: "a@b".into(),
            timestamp: header.timestamp,
            seq: 42,
        };
        assert!(acknowledges(&ack, OperatorVerb::Pause, &header));
        assert!(!acknowledges(&ack, OperatorVerb::Stop, &header));
        let other = Header::new(Time::from_nanos(5_000_000_008), 42, GROUND_FRAME);
        assert!(!acknowledges(&ack, OperatorVerb::Pause, &other));
        let again = Header::new(header.timestamp, 43, GROUND_FRAME);
        assert!(!acknowledges(&ack, OperatorVerb::Pause, &again));
    }
}
