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
    /// Start it again after a back-off, `backoff_s` after its first exit within `window_s` and
    /// doubling with each further one up to `backoff_max_s`, at most `max_restarts` times within
    /// any `window_s`; one more exit in that window ends the run.
    After {
        backoff_s: f64,
        backoff_max_s: f64,
        max_restarts: usize,
        window_s: f64,
    },
}

impl Restart {
    /// The stack's restartable processes (perception, planner): from 0.5 s to 8 s, five
    /// times a minute.
    pub const TRANSIENT: Restart = Restart::After {
        backoff_s: 0.5,
        backoff_max_s: 8.0,
        max_restarts: 5,
        window_s: 60.0,
    };
}

/// One process of the stack.
#[derive(Debug, Clone, PartialEq)]
pub struct MemberSpec {
    pub name: &'static str,
    pub restart: Restart,
    /// Stopped before every other (the servo: the robot stops moving before anything it
    /// depends on goes).
    pub stops_first: bool,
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
    /// `name` exited and will be started again in `after_s`: the `restarts`-th time within the
    /// window (for the log; the start comes from [`Supervisor::poll`]).
    Restarting {
        name: &'static str,
        exit: Exit,
        after_s: f64,
        restarts: usize,
    },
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
    /// When each process exited within its window, for its restart budget.
    exits_s: Vec<Vec<f64>>,
    /// How often each process has been restarted over the whole run.
    restarts: Vec<usize>,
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
            restarts: vec![0; n],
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
                backoff_max_s,
                max_restarts,
                window_s,
            } => {
                self.restarts[k] += 1;
                let exits = &mut self.exits_s[k];
                exits.retain(|t| now_s - t < window_s);
                exits.push(now_s);
                let count = exits.len();
                if count > max_restarts {
                    self.states[k] = MemberState::Exited(exit);
                    self.restarts[k] -= 1;
                    return self.end(format!(
                        "{name} exited ({exit}) {count} times within {window_s:.0} s"
                    ));
                }
                let after_s = (backoff_s * 2f64.powi(count as i32 - 1)).min(backoff_max_s);
                self.states[k] = MemberState::Restarting {
                    at_s: now_s + after_s,
                };
                vec![Action::Restarting {
                    name: self.specs[k].name,
                    exit,
                    after_s,
                    restarts: count,
                }]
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

    /// The stop's order: those that stop first (the servo, which quick-stops its drives),
    /// then the rest in the reverse of the start's, so that no process loses what it needs
    /// while it still runs (the hardware goes last).
    pub fn stop_order(&self) -> impl Iterator<Item = &'static str> + '_ {
        let first = self.specs.iter().filter(|s| s.stops_first);
        let rest = self.specs.iter().rev().filter(|s| !s.stops_first);
        first.chain(rest).map(|s| s.name)
    }

    pub fn state(&self, name: &str) -> Option<MemberState> {
        self.index(name).map(|k| self.states[k])
    }

    /// How often `name` has been started again (or is about to be) over the run.
    pub fn restarts(&self, name: &str) -> usize {
        self.index(name).map_or(0, |k| self.restarts[k])
    }

    /// Every process's restarts, in the start order.
    pub fn all_restarts(&self) -> impl Iterator<Item = (&'static str, usize)> + '_ {
        self.specs
            .iter()
            .map(|s| s.name)
            .zip(self.restarts.iter().copied())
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
                stops_first: false,
            },
            MemberSpec {
                name: "perception",
                restart,
                stops_first: false,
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
        // One that stops first goes before the reverse order of the rest.
        let member = |name, stops_first| MemberSpec {
            name,
            restart: Restart::Never,
            stops_first,
        };
        let s = Supervisor::new(vec![
            member("sim", false),
            member("servo", true),
            member("perception", false),
            member("planner", false),
        ]);
        assert_eq!(
            s.stop_order().collect::<Vec<_>>(),
            ["servo", "planner", "perception", "sim"]
        );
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
            backoff_max_s: 8.0,
            max_restarts: 2,
            window_s: 60.0,
        });
        running(&mut s);
        assert_eq!(
            s.exited("perception", Exit::Signal(9), 10.0),
            [Action::Restarting {
                name: "perception",
                exit: Exit::Signal(9),
                after_s: 1.0,
                restarts: 1
            }]
        );
        assert!(s.poll(10.5).is_empty(), "not before the back-off");
        assert_eq!(s.poll(11.0), [Action::Start("perception")]);
        s.started("perception", 11.0);
        assert!(s.poll(11.5).is_empty(), "started once");
        // The second exit within the window waits twice as long.
        assert!(matches!(
            s.exited("perception", Exit::Code(1), 20.0)[..],
            [Action::Restarting { after_s, restarts: 2, .. }] if after_s == 2.0
        ));
        assert!(s.poll(21.5).is_empty(), "not before the doubled back-off");
        assert_eq!(s.poll(22.0), [Action::Start("perception")]);
        s.started("perception", 22.0);
        assert_eq!(s.restarts("perception"), 2);
        assert_eq!(
            s.all_restarts().collect::<Vec<_>>(),
            [("sim", 0), ("perception", 2)]
        );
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
            backoff_max_s: 8.0,
            max_restarts: 1,
            window_s: 10.0,
        });
        running(&mut s);
        for t in [0.0, 20.0, 40.0] {
            // Alone in its window: the first back-off each time.
            assert!(
                matches!(
                    s.exited("perception", Exit::Code(1), t)[..],
                    [Action::Restarting { after_s, restarts: 1, .. }] if after_s == 0.5
                ),
                "{t} s"
            );
            assert_eq!(s.poll(t + 0.5), [Action::Start("perception")]);
            s.started("perception", t + 0.5);
        }
        assert_eq!(s.restarts("perception"), 3);
        assert!(matches!(
            s.exited("perception", Exit::Code(1), 45.0)[..],
            [Action::EndRun { .. }]
        ));
    }

    #[test]
    fn the_back_off_doubles_up_to_its_ceiling() {
        let mut s = stack(Restart::TRANSIENT);
        running(&mut s);
        let mut waits = Vec::new();
        for k in 0..5 {
            let t = k as f64 * 10.0;
            for action in s.exited("perception", Exit::Signal(9), t) {
                if let Action::Restarting { after_s, .. } = action {
                    waits.push(after_s);
                }
            }
            s.started("perception", t + 8.0);
        }
        assert_eq!(waits, [0.5, 1.0, 2.0, 4.0, 8.0]);
        // The sixth within the minute is one too many.
        assert!(matches!(
            s.exited("perception", Exit::Signal(9), 55.0)[..],
            [Action::EndRun { .. }]
        ));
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
