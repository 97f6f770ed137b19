//! Which SYNC the drives' feedback answers. Every SYNC gets one TPDO1 from each drive, but a
//! loaded bus may deliver it cycles later, and the loop keeps sending SYNCs meanwhile (they
//! keep the drives in step). So the answers are counted, SYNC by SYNC: new commands go out with
//! a SYNC, and the plan moves on again only once every drive has answered that SYNC, so that
//! a leg reaching for the ground never goes on with feedback older than its last commands.

/// Each drive's answers against the SYNCs sent on one bus.
#[derive(Debug, Clone, PartialEq)]
pub struct SyncAnswers {
    syncs_sent: u64,
    /// Answers per drive, never more than the SYNCs sent: an answer to a SYNC from before the
    /// count began (the bring-up's) is no answer to the loop's.
    answers: Vec<u64>,
    /// The SYNC sent with the last new commands.
    awaited: u64,
}

impl SyncAnswers {
    /// For `drives` drives, none of them owing anything.
    pub fn new(drives: usize) -> Self {
        Self {
            syncs_sent: 0,
            answers: vec![0; drives],
            awaited: 0,
        }
    }

    /// A SYNC went out.
    pub fn sync_sent(&mut self) {
        self.syncs_sent += 1;
    }

    /// The next SYNC carries new commands: the next move waits for every answer to it.
    pub fn await_next_sync(&mut self) {
        self.awaited = self.syncs_sent + 1;
    }

    /// Drive `drive` answered a SYNC (its TPDO1 came in).
    pub fn answer(&mut self, drive: usize) {
        if let Some(a) = self.answers.get_mut(drive) {
            *a = (*a + 1).min(self.syncs_sent);
        }
    }

    /// Whether every drive has answered the SYNC sent with the last new commands.
    pub fn answered(&self) -> bool {
        self.answers.iter().all(|a| *a >= self.awaited)
    }

    /// SYNCs sent and not yet answered by the slowest drive.
    pub fn owed(&self) -> u64 {
        let least = self
            .answers
            .iter()
            .copied()
            .min()
            .unwrap_or(self.syncs_sent);
        self.syncs_sent - least
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_next_move_waits_for_the_answer_to_the_sync_of_the_last_commands() {
        let mut a = SyncAnswers::new(3);
        assert!(a.answered(), "nothing awaited at the start");
        // New commands with SYNC 1.
        a.await_next_sync();
        a.sync_sent();
        assert!(!a.answered());
        // Held: the same commands with SYNCs 2 and 3, still unanswered.
        a.sync_sent();
        a.sync_sent();
        assert_eq!(a.owed(), 3);
        a.answer(0);
        a.answer(1);
        assert!(!a.answered(), "drive 2 has not answered SYNC 1");
        a.answer(2);
        assert!(a.answered(), "every drive answered SYNC 1");
        assert_eq!(a.owed(), 2, "SYNCs 2 and 3 are still on their way");
        // New commands with SYNC 4: the answers to 2 and 3 do not count for it.
        a.await_next_sync();
        a.sync_sent();
        for _ in 0..2 {
            for d in 0..3 {
                a.answer(d);
            }
        }
        assert!(!a.answered(), "answers to the held SYNCs 2 and 3 only");
        for d in 0..3 {
            a.answer(d);
        }
        assert!(a.answered());
        assert_eq!(a.owed(), 0);
    }

    #[test]
    fn answers_to_syncs_before_the_count_began_are_not_counted() {
        let mut a = SyncAnswers::new(2);
        // Late answers to the bring-up's SYNCs.
        a.answer(0);
        a.answer(1);
        a.answer(0);
        a.await_next_sync();
        a.sync_sent();
        assert!(!a.answered(), "no answer yet to the loop's first SYNC");
        a.answer(0);
        a.answer(1);
        assert!(a.answered());
        // An unknown drive index changes nothing.
        a.answer(7);
        assert_eq!(a.owed(), 0);
    }

    #[test]
    fn a_lost_answer_is_made_up_by_the_next_one() {
        let mut a = SyncAnswers::new(1);
        a.await_next_sync();
        a.sync_sent();
        // Its answer is lost; a held SYNC follows and is answered.
        a.sync_sent();
        assert!(!a.answered());
        a.answer(0);
        assert!(
            a.answered(),
            "the feedback is as new as the commands' SYNC at least"
        );
    }
}
