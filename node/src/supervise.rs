//! The launcher's supervision as a core: the order the stack's processes start in, what each
//! one's exit means (the run ends, or the process starts again after a back-off, within a
//! budget of restarts), and the order of the stop. Processes' starts and exits and the time go
//! in; actions come out. The launcher's shell (`hexapod/src/launch.rs`) spawns, polls and signals,
//! and decides nothing.

use std::fmt;

/// What a process's exit means.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Restart {
    /// The run cannot go on without it: its exit ends the run.
    Never,
    /// Start it again `backoff_s` after it exits, at most `max_restarts` times within any
    /// `window_s`; one more exit in that window ends the run.
    After {
        backoff_s: f64,
        max_restarts: usize,
        window_s: f64,
    },
}

/// One process of the stack.
#[derive(Debug, Clone, PartialEq)]
pub struct MemberSpec {
    pub name: &'static str,
    pub restart: Restart,
}

/// How a process ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    Code(i32),
    Signal(i32),
}

impl Exit {
    pub fn of(status: std::process::ExitStatus) -> Self {
        use std::os::unix::process::ExitStatusExt;
        match (status.code(), status.signal()) {
            (Some(code), _) => Self::Code(code),
            (None, Some(signal)) => Self::Signal(signal),
            (None, None) => Self::Code(-1),
        }
    }
}

impl fmt::Display for Exit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Code(code) => write!(f, "exit status: {code}"),
            Self::Signal(signal) => write!(f, "signal: {signal}"),
        }
    }
}

/// What the shell is to do.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Spawn this process.
    Start(&'static str),
    /// The run is over: stop every process, in [`Supervisor::stop_order`].
    EndRun { reason: String },
}

/// Where a process stands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MemberState {
    NotStarted,
    Running {
        since_s: f64,
    },
    /// Exited; to start again at `at_s`.
    Restarting {
        at_s: f64,
    },
    /// Exited for good.
    Exited(Exit),
}

/// The stack's processes and their states.
#[derive(Debug, Clone)]
pub struct Supervisor {
    specs: Vec<MemberSpec>,
    states: Vec<MemberState>,
    /// When each process exited, for its restart budget.
    exits_s: Vec<Vec<f64>>,
    ended: bool,
}

impl Supervisor {
    /// The processes in their start order (each may need the ones before it).
    pub fn new(specs: Vec<MemberSpec>) -> Self {
        let n = specs.len();
        Self {
            specs,
            states: vec![MemberState::NotStarted; n],
            exits_s: vec![Vec::new(); n],
            ended: false,
        }
    }

    /// Start every process, in order.
    pub fn start(&self) -> Vec<Action> {
        self.specs.iter().map(|s| Action::Start(s.name)).collect()
    }

    /// The shell spawned `name`.
    pub fn started(&mut self, name: &str, now_s: f64) {
        if let Some(k) = self.index(name) {
            self.states[k] = MemberState::Running { since_s: now_s };
        }
    }

    /// `name` could not be spawned: the run ends.
    pub fn failed_to_start(&mut self, name: &str, why: &str) -> Vec<Action> {
        self.end(format!("starting {name}: {why}"))
    }

    /// `name` exited at `now_s`.
    pub fn exited(&mut self, name: &str, exit: Exit, now_s: f64) -> Vec<Action> {
        let Some(k) = self.index(name) else {
            return Vec::new();
        };
        if self.ended {
            self.states[k] = MemberState::Exited(exit);
            return Vec::new();
        }
        match self.specs[k].restart {
            Restart::Never => {
                self.states[k] = MemberState::Exited(exit);
                self.end(format!("{name} exited ({exit})"))
            }
            Restart::After {
                backoff_s,
                max_restarts,
                window_s,
            } => {
                let exits = &mut self.exits_s[k];
                exits.retain(|t| now_s - t < window_s);
                exits.push(now_s);
                let count = exits.len();
                if count > max_restarts {
                    self.states[k] = MemberState::Exited(exit);
                    return self.end(format!(
                        "{name} exited ({exit}) {count} times within {window_s:.0} s"
                    ));
                }
                self.states[k] = MemberState::Restarting {
                    at_s: now_s + backoff_s,
                };
                Vec::new()
            }
        }
    }

    /// The restarts due by `now_s`.
    pub fn poll(&mut self, now_s: f64) -> Vec<Action> {
        if self.ended {
            return Vec::new();
        }
        self.specs
            .iter()
            .zip(&self.states)
            .filter(
                |(_, state)| matches!(state, MemberState::Restarting { at_s } if *at_s <= now_s),
            )
            .map(|(spec, _)| Action::Start(spec.name))
            .collect()
    }

    /// The run ends for `reason` (the walk's own verdict, a signal): exits from now on are the
    /// stop's.
    pub fn end(&mut self, reason: String) -> Vec<Action> {
        if std::mem::replace(&mut self.ended, true) {
            return Vec::new();
        }
        vec![Action::EndRun { reason }]
    }

    /// The stop's order: the reverse of the start's, so that no process loses what it needs
    /// while it still runs (the servo quick-stops its drives before the hardware goes).
    pub fn stop_order(&self) -> impl Iterator<Item = &'static str> + '_ {
        self.specs.iter().rev().map(|s| s.name)
    }

    pub fn state(&self, name: &str) -> Option<MemberState> {
        self.index(name).map(|k| self.states[k])
    }

    /// How often `name` has been started again.
    pub fn restarts(&self, name: &str) -> usize {
        self.index(name).map_or(0, |k| self.exits_s[k].len())
    }

    fn index(&self, name: &str) -> Option<usize> {
        self.specs.iter().position(|s| s.name == name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stack(restart: Restart) -> Supervisor {
        Supervisor::new(vec![
            MemberSpec {
                name: "sim",
                restart: Restart::Never,
            },
            MemberSpec {
                name: "perception",
                restart,
            },
        ])
    }

    fn running(s: &mut Supervisor) {
        for a in s.start() {
            let Action::Start(name) = a else {
                panic!("{a:?}")
            };
            s.started(name, 0.0);
        }
    }

    #[test]
    fn processes_start_in_order_and_stop_in_reverse() {
        let s = stack(Restart::Never);
        assert_eq!(
            s.start(),
            [Action::Start("sim"), Action::Start("perception")]
        );
        assert_eq!(s.stop_order().collect::<Vec<_>>(), ["perception", "sim"]);
    }

    #[test]
    fn an_exit_of_a_process_the_run_needs_ends_it_once_with_its_status() {
        let mut s = stack(Restart::Never);
        running(&mut s);
        let actions = s.exited("perception", Exit::Signal(9), 3.0);
        assert_eq!(
            actions,
            [Action::EndRun {
                reason: "perception exited (signal: 9)".into()
            }]
        );
        assert_eq!(
            s.state("perception"),
            Some(MemberState::Exited(Exit::Signal(9)))
        );
        // The stop's exits end nothing more.
        assert!(s.exited("sim", Exit::Code(0), 3.5).is_empty());
        assert!(s.poll(10.0).is_empty());
    }

    #[test]
    fn a_restartable_process_starts_again_after_its_backoff_within_its_budget() {
        let mut s = stack(Restart::After {
            backoff_s: 1.0,
            max_restarts: 2,
            window_s: 60.0,
        });
        running(&mut s);
        assert!(s.exited("perception", Exit::Signal(9), 10.0).is_empty());
        assert!(s.poll(10.5).is_empty(), "not before the back-off");
        assert_eq!(s.poll(11.0), [Action::Start("perception")]);
        s.started("perception", 11.0);
        assert!(s.poll(11.5).is_empty(), "started once");
        assert!(s.exited("perception", Exit::Code(1), 20.0).is_empty());
        assert_eq!(s.poll(21.0), [Action::Start("perception")]);
        s.started("perception", 21.0);
        assert_eq!(s.restarts("perception"), 2);
        // A third exit within the minute ends the run.
        let ended = s.exited("perception", Exit::Code(1), 30.0);
        assert_eq!(
            ended,
            [Action::EndRun {
                reason: "perception exited (exit status: 1) 3 times within 60 s".into()
            }]
        );
    }

    #[test]
    fn exits_older_than_the_window_leave_the_budget() {
        let mut s = stack(Restart::After {
            backoff_s: 0.5,
            max_restarts: 1,
            window_s: 10.0,
        });
        running(&mut s);
        for t in [0.0, 20.0, 40.0] {
            assert!(s.exited("perception", Exit::Code(1), t).is_empty(), "{t} s");
            assert_eq!(s.poll(t + 0.5), [Action::Start("perception")]);
            s.started("perception", t + 0.5);
        }
        assert!(!s.exited("perception", Exit::Code(1), 45.0).is_empty());
    }

    #[test]
    fn the_run_ends_once_whatever_ends_it() {
        let mut s = stack(Restart::Never);
        running(&mut s);
        assert_eq!(
            s.end("SIGTERM".into()),
            [Action::EndRun {
                reason: "SIGTERM".into()
            }]
        );
        assert!(s.exited("sim", Exit::Code(0), 1.0).is_empty());
        assert!(s.end("again".into()).is_empty());
    }
}
