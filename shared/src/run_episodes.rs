//! Which of a run's recorded episodes the run counted, as metrics.jsonl counts them:
//! what `replay --report` and `sim-pool scene` take from a run directory's
//! recordings (one per start of a resumed run, oldest first).
//!
//! - A job re-issued to a second sim was recorded twice: its first episode counts.
//! - A resumed run runs the generation it was stopped in again, in its next
//!   recording: each later recording replaces the earlier ones' episodes from its
//!   first generation on.
//! - Episodes past the last generation summary are a stopped (or still running)
//!   run's generation in progress, which metrics.jsonl does not count either.

use crate::slab::JobKind;

/// The kind of an episode of the search (a population member or an improved
/// policy); None for every other slab (benchmarks, replayed experience, unknown codes).
pub fn search_kind(job_kind: u32) -> Option<JobKind> {
    JobKind::from_u32(job_kind).filter(|k| matches!(k, JobKind::Population | JobKind::Improved))
}

/// What [`counted`] needs of a recorded episode.
pub trait RunEpisode {
    fn job_id(&self) -> u64;
    fn generation(&self) -> u32;
}

/// A run's counted episodes, in run order.
#[derive(Debug, PartialEq)]
pub struct Counted<T> {
    pub episodes: Vec<T>,
    /// Episodes left out as past the last summary.
    pub unfinished: u64,
}

/// The episodes the run counted, from each recording's episodes of the search (in
/// file order, oldest recording first) and the last generation with a summary
/// (None: no summary, nothing is left out as unfinished).
pub fn counted<T: RunEpisode>(recordings: Vec<Vec<T>>, last_summary: Option<u32>) -> Counted<T> {
    let mut episodes: Vec<T> = Vec::new();
    for recording in recordings {
        if let Some(from) = recording.first().map(T::generation) {
            episodes.retain(|e| e.generation() < from);
        }
        episodes.extend(recording);
    }
    let mut seen = std::collections::HashSet::new();
    episodes.retain(|e| seen.insert(e.job_id()));
    let mut unfinished = 0;
    if let Some(last) = last_summary {
        let before = episodes.len();
        episodes.retain(|e| e.generation() <= last);
        unfinished = (before - episodes.len()) as u64;
    }
    Counted { episodes, unfinished }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// (job id, generation, which recording it came from).
    #[derive(Clone, Copy, Debug, PartialEq)]
    struct Ep(u64, u32, usize);

    impl RunEpisode for Ep {
        fn job_id(&self) -> u64 {
            self.0
        }
        fn generation(&self) -> u32 {
            self.1
        }
    }

    #[test]
    fn a_re_issued_job_counts_once() {
        let got = counted(vec![vec![Ep(0, 0, 0), Ep(1, 0, 0), Ep(0, 0, 0), Ep(2, 1, 0)]], Some(1));
        assert_eq!(got, Counted { episodes: vec![Ep(0, 0, 0), Ep(1, 0, 0), Ep(2, 1, 0)], unfinished: 0 });
    }

    #[test]
    fn a_resumed_recording_replaces_the_generation_it_ran_again() {
        // Stopped in generation 1; the resumed run starts over at generation 1 with the same job ids.
        let first = vec![Ep(0, 0, 0), Ep(1, 0, 0), Ep(2, 1, 0)];
        let second = vec![Ep(2, 1, 1), Ep(3, 1, 1), Ep(4, 2, 1)];
        let got = counted(vec![first, vec![], second], Some(2));
        assert_eq!(got.episodes, vec![Ep(0, 0, 0), Ep(1, 0, 0), Ep(2, 1, 1), Ep(3, 1, 1), Ep(4, 2, 1)]);
    }

    #[test]
    fn episodes_past_the_last_summary_are_unfinished() {
        let got = counted(vec![vec![Ep(0, 0, 0), Ep(1, 1, 0), Ep(2, 2, 0)]], Some(0));
        assert_eq!(got, Counted { episodes: vec![Ep(0, 0, 0)], unfinished: 2 });
        let none = counted(vec![vec![Ep(0, 0, 0), Ep(1, 1, 0)]], None);
        assert_eq!(none.unfinished, 0);
        assert_eq!(none.episodes.len(), 2);
    }

    #[test]
    fn only_population_and_improved_jobs_are_the_search() {
        assert_eq!(search_kind(JobKind::Population as u32), Some(JobKind::Population));
        assert_eq!(search_kind(JobKind::Improved as u32), Some(JobKind::Improved));
        assert_eq!(search_kind(JobKind::Bench as u32), None);
        assert_eq!(search_kind(JobKind::Replayed as u32), None);
        assert_eq!(search_kind(0), None);
    }
}
