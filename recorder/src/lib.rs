//! What is done with a run's output besides running it: the recorder process
//! (`recorder`, src/main.rs) that captures the slabs to MCAP, and the offline tools
//! over run directories and recordings: `replay` (summaries, --report, republishing,
//! --foxglove through sim-pool) and `results` (Table 1 beside the paper's, Figs. 5-8).
//! Links neither MuJoCo nor libtorch, and none of the search: it reads only the run
//! directory's contract and the recording format, both in `shared`.
//!
//! - [`results`]: Table 1 and the figures' data from run directories.
//! - [`corridor`]: how far along Ant-Maze's corridor runs got by episode budgets.
//! - [`figures`]: the paper's figures as PNGs (`replay --report`, `results`).

pub mod corridor;
pub mod figures;
pub mod results;
