//! `launch/experiment.sh`: a grid of runs (envs x methods x presets x seeds), each cell
//! a run directory `OUT/runs/ENV-ALGO-PRESET-sSEED` that `launch/run.sh` makes, runs
//! and, when it was stopped, resumes. The same command run again goes on where the
//! grid stopped: finished cells are skipped, stopped ones resumed.
//!
//! - this file: the grid's command line, its cells in their fixed order, shards.
//! - [`cell`]: a cell's state, read from its run directory, and the lock an experiment
//!   holds on a cell it runs.
//! - [`runner`]: runs the cells, J at a time, with a progress line per start and end.
//! - [`stop`]: SIGINT/SIGTERM/SIGHUP, which stop the cells cleanly.
//!
//! Cells are numbered from 0 in this order, whatever order the lists were given in:
//! seeds (ascending) change slowest, then envs (ant-maze, ant-push, ant-fall), then
//! methods (ns-ga, ns-rl, ns-es, ns-lc), then presets (paper, authors-code). A grid
//! stopped part-way has every env, method and preset of its first seeds.

pub mod cell;
pub mod runner;
pub mod stop;

use std::path::PathBuf;
use std::str::FromStr;

use clap::Parser;
use shared::cli::bad_input;
use shared::config::{Algo, Preset, RunConfig};
use shared::env::EnvName;
use shared::transport::RunId;

use crate::new_run::{NewRun, DEFAULT_GENERATIONS};
use shared::config::overrides;

/// The folder under `--out` that holds the cells' run directories.
pub const RUNS_DIR: &str = "runs";

#[derive(Parser, Debug)]
#[command(
    name = "experiment.sh",
    version,
    about = "Run a grid of nsrl runs (envs x methods x presets x seeds), resumably",
    after_help = "Cells are run directories OUT/runs/ENV-ALGO-PRESET-sSEED. Run the same command again to go on after a \
                  crash or Ctrl-C: finished cells are skipped, stopped ones resumed. At the end OUT/results.md, \
                  OUT/results.json and Fig. 5 per env are written (launch/results.sh OUT does it on demand)."
)]
pub struct ExperimentArgs {
    /// Envs, comma-separated: ant-maze, ant-push, ant-fall.
    #[arg(long, required = true, value_delimiter = ',', value_parser = shared::cli::env_name)]
    pub envs: Vec<EnvName>,
    /// Methods, comma-separated: ns-ga, ns-rl, ns-es, ns-lc.
    #[arg(long, required = true, value_delimiter = ',', value_parser = parse_algo)]
    pub algos: Vec<Algo>,
    /// Presets, comma-separated: paper, authors-code.
    #[arg(long, value_delimiter = ',', default_value = "paper", value_parser = parse_preset)]
    pub presets: Vec<Preset>,
    /// Seeds, comma-separated, e.g. 1,2,3,4,5.
    #[arg(long, required = true, value_delimiter = ',')]
    pub seeds: Vec<u64>,
    /// The grid's folder: its cells go in OUT/runs/, its results in OUT/.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Generations of each cell, unless it reaches the goal first.
    #[arg(long, default_value_t = DEFAULT_GENERATIONS, value_parser = shared::cli::count_u32)]
    pub generations: u32,
    /// Sims per cell (default: the cores divided by --parallel, at least 1).
    #[arg(long, value_parser = shared::cli::count)]
    pub sims: Option<usize>,
    /// Cells run at once.
    #[arg(long, default_value_t = 1, value_parser = shared::cli::count)]
    pub parallel: usize,
    /// Run only shard I of N (I from 0 to N-1): the cells whose number is I modulo N.
    #[arg(long, value_name = "I/N")]
    pub shard: Option<Shard>,
    /// A config.toml field of every cell, e.g. --set ga.population=20 (repeatable); a
    /// method's own section ([rl], [ddpg], [es], [lc]) goes to that method's cells only.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Cells do not record their slabs (launch/run.sh --no-record).
    #[arg(long)]
    pub no_record: bool,
    /// List the cells and their state; run nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// launch/run.sh, which runs each cell (launch/experiment.sh passes its own).
    #[arg(long, hide = true, value_name = "PATH")]
    pub run_sh: Option<PathBuf>,
}

fn parse_algo(s: &str) -> Result<Algo, String> {
    s.parse()
}

fn parse_preset(s: &str) -> Result<Preset, String> {
    s.parse().map_err(|e: shared::config::UnknownPreset| e.to_string())
}

/// `--shard I/N`: every N-th cell starting at cell I, I counted from 0.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    /// The whole grid: one shard.
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    pub fn takes(self, cell: usize) -> bool {
        cell % self.count == self.index
    }
}

impl FromStr for Shard {
    type Err = String;

    fn from_str(s: &str) -> Result<Shard, String> {
        let refuse = || format!("expected I/N with 0 <= I < N (I counts from 0: with Slurm, --array=0-$((N-1)) and --shard $SLURM_ARRAY_TASK_ID/N), got {s:?}");
        let (i, n) = s.split_once('/').ok_or_else(refuse)?;
        let (index, count) = (i.trim().parse::<usize>().map_err(|_| refuse())?, n.trim().parse::<usize>().map_err(|_| refuse())?);
        if count == 0 || index >= count {
            return Err(refuse());
        }
        Ok(Shard { index, count })
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// What every cell of a grid shares, and the lists its cells are made from, in the
/// grid's order.
#[derive(Clone, Debug, PartialEq)]
pub struct Grid {
    pub envs: Vec<EnvName>,
    pub algos: Vec<Algo>,
    pub presets: Vec<Preset>,
    pub seeds: Vec<u64>,
    pub generations: u32,
    pub overrides: Vec<String>,
}

/// One run of the grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Cell {
    /// Its number in the grid's order (shards are taken by it).
    pub index: usize,
    pub env: EnvName,
    pub algo: Algo,
    pub preset: Preset,
    pub seed: u64,
}

impl Cell {
    /// Its run directory's name under OUT/runs/.
    pub fn name(&self) -> String {
        format!("{}-{}-{}-s{}", self.env, self.algo, self.preset, self.seed)
    }
}

/// Sorts `items` into their order in `all` and refuses one given twice.
fn canonical<T: Copy + PartialEq + std::fmt::Display>(flag: &str, mut items: Vec<T>, all: &[T]) -> anyhow::Result<Vec<T>> {
    let rank = |x: &T| all.iter().position(|a| a == x).expect("parsed from the list of all");
    items.sort_by_key(rank);
    if let Some(w) = items.windows(2).find(|w| w[0] == w[1]) {
        return Err(bad_input(format!("{flag}: {} is given twice", w[0])));
    }
    Ok(items)
}

impl Grid {
    /// The grid of the command line, its lists in the grid's order; a name or seed
    /// given twice is refused.
    pub fn new(args: &ExperimentArgs) -> anyhow::Result<Grid> {
        let mut seeds = args.seeds.clone();
        seeds.sort_unstable();
        if let Some(w) = seeds.windows(2).find(|w| w[0] == w[1]) {
            return Err(bad_input(format!("--seeds: {} is given twice", w[0])));
        }
        let algos = canonical("--algos", args.algos.clone(), &Algo::ALL)?;
        // A method's own section goes to that method's cells only, but to some cell.
        for o in &args.overrides {
            if let Some(owner) = overrides::owner_of(o).filter(|&owner| !algos.iter().any(|a| a.may_set_sections_of(owner))) {
                let setters = Algo::setters_of(owner);
                return Err(bad_input(format!("--set {o}: it is a setting of {setters} only, and no cell of the grid is {}", setters.replace(" and ", " or "))));
            }
        }
        Ok(Grid {
            envs: canonical("--envs", args.envs.clone(), &EnvName::ALL)?,
            algos,
            presets: canonical("--presets", args.presets.clone(), &Preset::ALL)?,
            seeds,
            generations: args.generations,
            overrides: args.overrides.clone(),
        })
    }

    /// The `--set` assignments a cell of `algo` takes: all but those of another
    /// method's own section ([`Algo::own_sections`]).
    pub fn overrides_for(&self, algo: Algo) -> Vec<String> {
        self.overrides.iter().filter(|o| overrides::owner_of(o).is_none_or(|owner| algo.may_set_sections_of(owner))).cloned().collect()
    }

    /// Every cell, numbered in the grid's order (see the module's documentation).
    pub fn cells(&self) -> Vec<Cell> {
        let mut cells = Vec::new();
        for &seed in &self.seeds {
            for &env in &self.envs {
                for &algo in &self.algos {
                    for &preset in &self.presets {
                        cells.push(Cell { index: cells.len(), env, algo, preset, seed });
                    }
                }
            }
        }
        cells
    }

    /// The config.toml `launch/run.sh` makes for `cell` (any run id): bad `--set`
    /// values are refused here, naming the cell, before anything starts.
    pub fn config(&self, cell: &Cell) -> anyhow::Result<RunConfig> {
        NewRun::launched(cell.env, cell.algo, cell.preset, cell.seed, self.generations, &self.overrides_for(cell.algo))
            .config(RunId(0))
            .map_err(|e| bad_input(format!("cell {}: {e:#}", cell.name())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(line: &str) -> Result<ExperimentArgs, clap::Error> {
        ExperimentArgs::try_parse_from(std::iter::once("experiment.sh").chain(line.split_whitespace()))
    }

    fn grid(line: &str) -> anyhow::Result<Grid> {
        Grid::new(&args(line).unwrap())
    }

    #[test]
    fn lists_parse_into_the_grids_order_and_names_are_checked() {
        let g = grid("--envs ant-fall,ant-maze --algos ns-rl,ns-ga --presets authors-code,paper --seeds 3,1 --out x").unwrap();
        assert_eq!(g.envs, [EnvName::AntMaze, EnvName::AntFall]);
        assert_eq!(g.algos, [Algo::NsGa, Algo::NsRl]);
        assert_eq!(g.presets, [Preset::Paper, Preset::AuthorsCode]);
        assert_eq!((g.seeds.as_slice(), g.generations), ([1, 3].as_slice(), DEFAULT_GENERATIONS));
        assert_eq!(grid("--envs ant-maze --algos ns-ga --seeds 1 --out x").unwrap().presets, [Preset::Paper]);

        for (line, says) in [
            ("--envs ant-swim --algos ns-ga --seeds 1 --out x", "valid choices: ant-maze"),
            ("--envs ant-maze --algos ns-xx --seeds 1 --out x", "valid choices: ns-ga"),
            ("--envs ant-maze --algos ns-ga --presets authors --seeds 1 --out x", "valid presets"),
            ("--envs ant-maze --algos ns-ga --seeds 1,x --out x", "'x'"),
            ("--envs ant-maze --algos ns-ga --seeds 1 --out x --shard 2/2", "0 <= I < N"),
            ("--envs ant-maze --algos ns-ga --seeds 1 --out x --parallel 0", "--parallel"),
            ("--envs ant-maze --algos ns-ga --seeds 1", "--out"),
        ] {
            let e = args(line).unwrap_err();
            let text = shared::cli::one_line(&e);
            assert!(text.contains(says), "{line}: {text}");
        }
        for (line, says) in [
            ("--envs ant-maze,ant-maze --algos ns-ga --seeds 1 --out x", "--envs: ant-maze is given twice"),
            ("--envs ant-maze --algos ns-ga,ns-rl,ns-ga --seeds 1 --out x", "--algos: ns-ga is given twice"),
            ("--envs ant-maze --algos ns-ga --seeds 2,1,2 --out x", "--seeds: 2 is given twice"),
        ] {
            let e = grid(line).unwrap_err();
            assert!(shared::cli::is_bad_input(&e) && e.to_string() == says, "{line}: {e:#}");
        }
    }

    #[test]
    fn cells_go_seed_then_env_then_method_then_preset() {
        let g = grid("--envs ant-push,ant-maze --algos ns-ga --presets paper,authors-code --seeds 2,1 --out x").unwrap();
        let names: Vec<String> = g.cells().iter().map(Cell::name).collect();
        assert_eq!(
            names,
            [
                "ant-maze-ns-ga-paper-s1",
                "ant-maze-ns-ga-authors-code-s1",
                "ant-push-ns-ga-paper-s1",
                "ant-push-ns-ga-authors-code-s1",
                "ant-maze-ns-ga-paper-s2",
                "ant-maze-ns-ga-authors-code-s2",
                "ant-push-ns-ga-paper-s2",
                "ant-push-ns-ga-authors-code-s2",
            ]
        );
        assert!(g.cells().iter().enumerate().all(|(i, c)| c.index == i));
    }

    #[test]
    fn shards_are_disjoint_and_together_the_grid() {
        for s in ["1", "1/0", "-1/2", "a/b", "0/0", "3/3", ""] {
            assert!(s.parse::<Shard>().is_err(), "{s}");
        }
        assert_eq!("1/3".parse::<Shard>(), Ok(Shard { index: 1, count: 3 }));
        let g = grid("--envs ant-maze,ant-push,ant-fall --algos ns-ga,ns-rl,ns-es,ns-lc --presets paper,authors-code --seeds 1,2,3,4,5 --out x").unwrap();
        let cells = g.cells();
        assert_eq!(cells.len(), 120);
        for count in [1, 2, 7, 120, 200] {
            let mut seen = vec![0; cells.len()];
            for index in 0..count {
                let shard = Shard { index, count };
                for c in cells.iter().filter(|c| shard.takes(c.index)) {
                    seen[c.index] += 1;
                }
            }
            assert!(seen.iter().all(|&n| n == 1), "{count} shards: {seen:?}");
        }
        assert!(cells.iter().all(|c| Shard::WHOLE.takes(c.index)));
    }

    #[test]
    fn a_cells_config_is_run_shs_and_bad_sets_name_the_cell() {
        let g = grid("--envs ant-maze --algos ns-ga,ns-rl --seeds 4 --out x --generations 2 --set ga.population=10 --set rl.k=3").unwrap();
        let cells = g.cells();
        let cfg = g.config(&cells[1]).unwrap();
        assert_eq!((cfg.run.algo, cfg.run.seed, cfg.run.generations, cfg.ga.population, cfg.rl.k), (Algo::NsRl, 4, 2, 10, 3));
        let g = grid("--envs ant-maze --algos ns-ga,ns-rl --seeds 4 --out x --set ga.population=8").unwrap();
        g.config(&g.cells()[0]).unwrap();
        let e = g.config(&g.cells()[1]).unwrap_err();
        assert!(shared::cli::is_bad_input(&e), "{e:#}");
        assert_eq!(e.to_string(), "cell ant-maze-ns-rl-paper-s4: rl.k = 10 cannot exceed ga.population = 8", "NS-GA takes it, NS-RL does not");

        // A method's own section reaches its cells only (NS-GA's and NS-RL's reach each other).
        let g = grid("--envs ant-maze --algos ns-ga,ns-lc --seeds 1 --out x --set lc.population=12 --set rl.k=4 --set ga.population=20").unwrap();
        let [ga, lc] = [0, 1].map(|i| g.config(&g.cells()[i]).unwrap());
        assert_eq!((ga.lc, ga.rl.k, ga.ga.population), (None, 4, 20));
        assert_eq!((lc.lc.unwrap().population, lc.ga.population), (12, shared::config::GaConfig::default().population));
        assert_eq!(g.overrides_for(Algo::NsGa), ["rl.k=4", "ga.population=20"]);
        assert_eq!(g.overrides_for(Algo::NsLc), ["lc.population=12"]);
        let e = grid("--envs ant-maze --algos ns-ga,ns-lc --seeds 1 --out x --set es.sigma=0.1").unwrap_err();
        assert!(shared::cli::is_bad_input(&e), "{e:#}");
        assert_eq!(e.to_string(), "--set es.sigma=0.1: it is a setting of ns-es only, and no cell of the grid is ns-es");
    }
}
