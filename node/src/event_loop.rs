//! One shape for every process: [`Node::init`] loads the configuration, opens the session from
//! the shared arguments and declares the process's liveliness; its subscriptions, queryables,
//! timers and the process's own threads feed one event stream; SIGINT and SIGTERM arrive on it
//! as [`Event::Stop`]. A process is an init and one `match` over [`Node::next`], in the manner
//! of dora's node API.

use std::time::Duration;

use hexapod_model::config::{ConfigArgs, ConfigErrors, ConfigSet};
use hexapod_model::keys::{InvalidRobotId, Keys, Process, Topic};
use hexapod_model::messages::Message;
use thiserror::Error;
use tokio::signal::unix::{signal, Signal, SignalKind};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;
use zenoh::query::{Query, Queryable};
use zenoh::sample::Sample;

use crate::{MessagePublisher, NodeError, SessionArgs};

/// The command-line header of every process.
#[derive(Debug, Clone, clap::Args)]
pub struct ProcessArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    #[command(flatten)]
    pub session: SessionArgs,
    /// Robot id in the key expressions [default: robot.toml's id].
    #[arg(long)]
    pub robot_id: Option<String>,
}

/// Why a process could not start.
#[derive(Debug, Error)]
pub enum InitError {
    #[error(transparent)]
    Config(#[from] ConfigErrors),
    #[error(transparent)]
    RobotId(#[from] InvalidRobotId),
    #[error(transparent)]
    Node(#[from] NodeError),
    #[error("signal handler: {0}")]
    Signal(#[source] std::io::Error),
}

/// What a process reacts to. `I` names its inputs (subscriptions, queryables, timers); `L` is
/// what its own threads send.
#[derive(Debug)]
pub enum Event<I, L = ()> {
    /// A sample on input `I`'s key.
    Sample(I, Sample),
    /// A query on input `I`'s queryable.
    Query(I, Query),
    /// Timer `I` fired.
    Tick(I),
    /// From one of the process's own threads.
    Local(L),
    /// SIGINT or SIGTERM, or every source closed: the process stops.
    Stop,
}

/// Samples and queries waiting for the process: beyond this the session's reception waits, as
/// it does behind a subscriber's own default channel.
const EVENT_QUEUE: usize = 1024;

/// A process's session, configuration and event stream.
pub struct Node<I, L = ()> {
    pub set: ConfigSet,
    pub keys: Keys,
    pub session: zenoh::Session,
    _alive: LivelinessToken,
    tx: flume::Sender<Event<I, L>>,
    rx: flume::Receiver<Event<I, L>>,
    subscribers: Vec<Subscriber<()>>,
    queryables: Vec<Queryable<()>>,
    timers: Vec<tokio::task::JoinHandle<()>>,
    interrupt: Signal,
    terminate: Signal,
}

/// A sender of [`Event::Local`] for a process's own thread. It never blocks: a full queue drops
/// the event and says so (a real-time thread must not wait on the network side).
pub struct LocalSender<I, L> {
    tx: flume::Sender<Event<I, L>>,
}

impl<I, L> Clone for LocalSender<I, L> {
    fn clone(&self) -> Self {
        Self {
            tx: self.tx.clone(),
        }
    }
}

impl<I, L> LocalSender<I, L> {
    /// Whether the event was queued (false: the queue is full or the node has stopped).
    pub fn send(&self, event: L) -> bool {
        self.tx.try_send(Event::Local(event)).is_ok()
    }

    /// A thread's last word (that it has ended), waiting for room: the node must not miss it.
    pub fn send_last(&self, event: L) {
        let _ = self.tx.send(Event::Local(event));
    }
}

impl<I: Copy + Send + Sync + 'static, L: Send + 'static> Node<I, L> {
    /// Load the configuration, open the session and declare `process` alive.
    pub async fn init(args: &ProcessArgs, process: Process) -> Result<Self, InitError> {
        let set = ConfigSet::load(&args.config.config_dir)?;
        let keys = Keys::new(args.robot_id.as_deref().unwrap_or(&set.robot.id))?;
        let session = args.session.open_as(&set.dir, process.name()).await?;
        let alive = session
            .liveliness()
            .declare_token(keys.alive(process))
            .await
            .map_err(NodeError::zenoh)?;
        let (tx, rx) = flume::bounded(EVENT_QUEUE);
        Ok(Self {
            set,
            keys,
            session,
            _alive: alive,
            tx,
            rx,
            subscribers: Vec::new(),
            queryables: Vec::new(),
            timers: Vec::new(),
            interrupt: signal(SignalKind::interrupt()).map_err(InitError::Signal)?,
            terminate: signal(SignalKind::terminate()).map_err(InitError::Signal)?,
        })
    }

    /// Samples of `topic` arrive as `Event::Sample(input, _)`.
    pub async fn subscribe(&mut self, topic: Topic, input: I) -> Result<(), NodeError> {
        let tx = self.tx.clone();
        let subscriber = self
            .session
            .declare_subscriber(self.keys.topic(topic))
            .callback(move |sample| {
                let _ = tx.send(Event::Sample(input, sample));
            })
            .await
            .map_err(NodeError::zenoh)?;
        self.subscribers.push(subscriber);
        Ok(())
    }

    /// Queries on `topic` arrive as `Event::Query(input, _)`.
    pub async fn answer(&mut self, topic: Topic, input: I) -> Result<(), NodeError> {
        let tx = self.tx.clone();
        let queryable = self
            .session
            .declare_queryable(self.keys.topic(topic))
            .callback(move |query| {
                let _ = tx.send(Event::Query(input, query));
            })
            .await
            .map_err(NodeError::zenoh)?;
        self.queryables.push(queryable);
        Ok(())
    }

    /// `Event::Tick(input)` every `period` of wall time (a tick missed while the process was
    /// busy is skipped, not made up).
    pub fn every(&mut self, period: Duration, input: I) {
        let tx = self.tx.clone();
        self.timers.push(tokio::spawn(async move {
            let mut interval = tokio::time::interval(period);
            interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
            loop {
                interval.tick().await;
                if tx.send_async(Event::Tick(input)).await.is_err() {
                    break;
                }
            }
        }));
    }

    /// A sender for the process's own threads.
    pub fn local(&self) -> LocalSender<I, L> {
        LocalSender {
            tx: self.tx.clone(),
        }
    }

    /// A publisher of `T` on `topic`.
    pub async fn publisher<T: Message>(
        &self,
        topic: Topic,
    ) -> Result<MessagePublisher<T>, NodeError> {
        MessagePublisher::declare(&self.session, self.keys.topic(topic)).await
    }

    /// The next event.
    pub async fn next(&mut self) -> Event<I, L> {
        tokio::select! {
            event = self.rx.recv_async() => event.unwrap_or(Event::Stop),
            _ = self.interrupt.recv() => Event::Stop,
            _ = self.terminate.recv() => Event::Stop,
        }
    }

    /// Undeclare everything and close the session.
    pub async fn close(mut self) -> Result<(), NodeError> {
        // No one reads the events any more: a callback waiting for room in a full queue gets
        // its send refused at once instead of holding up the undeclaration.
        drop(std::mem::replace(&mut self.rx, flume::bounded(1).1));
        for timer in self.timers.drain(..) {
            timer.abort();
        }
        self.subscribers.clear();
        self.queryables.clear();
        self.session.close().await.map_err(NodeError::zenoh)
    }
}
