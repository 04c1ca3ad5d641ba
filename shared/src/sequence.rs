//! Loss counting from per-publisher sequence numbers. Every topic uses safe
//! overflow (a publisher never blocks), so a slow consumer loses the oldest samples;
//! each publisher numbers what it sends 0, 1, 2, ... and consumers count the gaps.

use std::collections::HashMap;
use std::hash::Hash;

/// Samples missing from streams of sequence numbers, one stream per key (a sim, a
/// replay tool, the evolver's population publisher).
#[derive(Clone, Debug)]
pub struct SequenceGaps<K> {
    next: HashMap<K, u64>,
    at_start: u64,
    between: u64,
}

impl<K> Default for SequenceGaps<K> {
    fn default() -> Self {
        SequenceGaps { next: HashMap::new(), at_start: 0, between: 0 }
    }
}

impl<K: Eq + Hash> SequenceGaps<K> {
    /// Counts one sample. A number below the one expected is a publisher that
    /// restarted under the same key (its numbers start again at 0): a new stream,
    /// not a loss.
    pub fn see(&mut self, stream: K, sequence: u64) {
        match self.next.get(&stream) {
            None => self.at_start += sequence,
            Some(&next) if sequence < next => {}
            Some(&next) => self.between += sequence - next,
        }
        self.next.insert(stream, sequence + 1);
    }

    /// Missing before the first sample seen of a stream: sent before this consumer
    /// attached, or lost right then. A consumer there from the start lost them; one
    /// that attached mid-run never could have had them.
    pub fn at_start(&self) -> u64 {
        self.at_start
    }

    /// Missing between samples seen: lost while attached.
    pub fn between(&self) -> u64 {
        self.between
    }

    pub fn total(&self) -> u64 {
        self.at_start + self.between
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_are_counted_per_stream() {
        let mut g = SequenceGaps::default();
        for (sim, seq) in [(0, 0), (1, 0), (0, 1), (0, 3), (1, 1), (2, 2), (0, 0), (0, 1)] {
            g.see(sim, seq);
        }
        // Sim 0 lost its sample 2, sim 2 was first seen at 2 (two before we
        // attached), and sim 0's restart from 0 is a new stream, not a loss.
        assert_eq!((g.between(), g.at_start(), g.total()), (1, 2, 3));
    }

    #[test]
    fn a_stream_without_gaps_loses_nothing() {
        let mut g = SequenceGaps::default();
        (0..100).for_each(|s| g.see("sim", s));
        assert_eq!(g.total(), 0);
    }
}
