//! The paper's Table 1, Fig. 5 and Figs. 6-8 from run directories: what each run took
//! to reach the goal (episodes, generations, wall seconds, from its metrics.jsonl),
//! the means per env, method and preset, and the paper's figures beside them; each
//! group's median run ([`median_run`]) and its archive (archive.csv) at shares of its
//! generations.

use std::cmp::Ordering;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::Serialize;
use shared::cli::{bad_input, OrBadInput};
use shared::config::{Algo, RunConfig, CONFIG_FILE};
use shared::env::{EnvName, EnvSpec};

use crate::figures::{generations_at_share, shown_after, ArchivePoint, ArchiveRow, EpisodesBox, ARCHIVE_SHARES_PCT};
use shared::run_dir::{read_archive, AnyGenerationMetrics, Origin, METRICS_FILE};

/// One cell of the paper's Table 1 (means of 5 runs, population 50).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PaperResult {
    pub env: EnvName,
    /// NS-GA, NS-LC, NS-ES or NS-RL.
    pub method: &'static str,
    pub episodes: f64,
    pub generations: f64,
    pub wall_s: f64,
}

const fn paper(env: EnvName, method: &'static str, episodes: f64, generations: f64, wall_s: f64) -> PaperResult {
    PaperResult { env, method, episodes, generations, wall_s }
}

/// Table 1 of the paper and its wall-clock times to goal (docs/reference.md#table-1).
pub const TABLE_1: [PaperResult; 12] = [
    paper(EnvName::AntMaze, "NS-GA", 33_290.0, 665.8, 20_573.0),
    paper(EnvName::AntMaze, "NS-LC", 36_190.0, 723.8, 23_632.0),
    paper(EnvName::AntMaze, "NS-ES", 69_220.0, 692.2, 42_017.0),
    paper(EnvName::AntMaze, "NS-RL", 26_856.0, 447.6, 19_985.0),
    paper(EnvName::AntPush, "NS-GA", 29_010.0, 580.2, 23_063.0),
    paper(EnvName::AntPush, "NS-LC", 30_110.0, 602.2, 24_359.0),
    paper(EnvName::AntPush, "NS-ES", 26_240.0, 262.4, 20_493.0),
    paper(EnvName::AntPush, "NS-RL", 21_624.0, 360.4, 19_930.0),
    paper(EnvName::AntFall, "NS-GA", 41_480.0, 829.6, 41_936.0),
    paper(EnvName::AntFall, "NS-LC", 37_860.0, 757.2, 39_639.0),
    paper(EnvName::AntFall, "NS-ES", 15_060.0, 150.6, 15_226.0),
    paper(EnvName::AntFall, "NS-RL", 36_300.0, 605.0, 42_350.0),
];

pub fn paper_result(env: EnvName, algo: Algo) -> Option<PaperResult> {
    TABLE_1.iter().copied().find(|p| p.env == env && p.method == algo.label())
}

/// How one run went, up to the generation that first reached the goal (or to its
/// last finished generation if none did).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RunOutcome {
    pub dir: PathBuf,
    pub env: EnvName,
    pub algo: Algo,
    pub preset: String,
    pub seed: u64,
    pub reached: bool,
    /// Generations evaluated (to the goal if reached).
    pub generations: u32,
    /// The run's generation limit (`run.generations`).
    pub generation_limit: u32,
    pub episodes: u64,
    pub wall_s: f64,
    pub best_goal_distance: f64,
    /// Fewest and most sims attached in a generation: wall seconds depend on them.
    pub sims: [usize; 2],
    /// The RL step's share of the wall time (time waiting for learners over the
    /// whole), NS-RL only; the paper reports 17%.
    pub rl_step_share: Option<f64>,
    /// The 1-based number of metrics.jsonl's last line when it was torn (no newline
    /// and not JSON: what a crash or a full disk leaves) and so left out.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub torn_line: Option<usize>,
    /// The run's env as its config has it (its success radius), for its figures.
    #[serde(skip)]
    pub spec: EnvSpec,
    /// The episodes run by the end of each generation read, in order.
    #[serde(skip)]
    pub episodes_by_generation: Vec<u64>,
}

impl RunOutcome {
    /// Reads a run directory's config.toml and metrics.jsonl. What is wrong with
    /// either is bad input, except a torn last line, which is left out (`torn_line`).
    pub fn read(dir: &Path) -> anyhow::Result<RunOutcome> {
        let cfg = RunConfig::load(dir).or_bad_input()?;
        let path = dir.join(METRICS_FILE);
        let bytes = std::fs::read(&path).with_context(|| format!("cannot read {}", path.display())).or_bad_input()?;
        // Not UTF-8 is not JSON either: such a line fails below, where it is named.
        let text = String::from_utf8_lossy(&bytes);
        let lines: Vec<(usize, &str)> = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()).collect();
        // The evolver ends each line with its newline: a last line without one was cut
        // while being written.
        let unfinished = if text.ends_with('\n') { None } else { lines.last().map(|&(i, _)| i) };
        let mut last: Option<AnyGenerationMetrics> = None;
        let mut torn_line = None;
        let (mut learner_s, mut sims, mut episodes_by_generation) = (0.0, [usize::MAX, 0], Vec::new());
        for (i, line) in lines {
            let m = match AnyGenerationMetrics::parse(line.as_bytes()) {
                Ok(m) => m,
                Err(_) if unfinished == Some(i) => {
                    torn_line = Some(i + 1);
                    break;
                }
                Err(e) => return Err(bad_input(format!("{} line {}: not a generation's metrics ({e})", path.display(), i + 1))),
            };
            learner_s += m.learner_s;
            episodes_by_generation.push(m.episodes);
            sims = [sims[0].min(m.sims), sims[1].max(m.sims)];
            let reached = m.reached;
            last = Some(m);
            if reached {
                break;
            }
        }
        let Some(last) = last else { return Err(bad_input(format!("{}: no generation has finished yet", path.display()))) };
        let algo = cfg.run.algo;
        Ok(RunOutcome {
            dir: dir.to_path_buf(),
            env: cfg.run.env,
            algo,
            preset: cfg.run.preset.clone(),
            seed: cfg.run.seed,
            reached: last.reached,
            generations: last.generation + 1,
            generation_limit: cfg.run.generations,
            episodes: last.episodes,
            wall_s: last.wall_s,
            best_goal_distance: last.best_goal_distance,
            sims,
            rl_step_share: (algo == Algo::NsRl && last.wall_s > 0.0).then(|| learner_s / last.wall_s),
            torn_line,
            spec: cfg.run.env_spec(),
            episodes_by_generation,
        })
    }

    /// Did the run end (goal or generation limit), or was it stopped before either?
    pub fn finished(&self) -> bool {
        self.reached || self.generations >= self.generation_limit
    }

    /// How the run ended, in a few words.
    pub fn outcome(&self) -> &'static str {
        if self.reached {
            "reached"
        } else if self.finished() {
            "not reached"
        } else {
            "not reached yet"
        }
    }
}

/// Orders a group's runs for its median, best first (docs/reference.md#median-run):
/// the runs that reached the goal by episodes to it, then those that did not (or not
/// yet) by best goal distance, as worse than any that reached; ties by seed, then by
/// run directory.
fn rank(a: &RunOutcome, b: &RunOutcome) -> Ordering {
    let by_outcome = match (a.reached, b.reached) {
        (true, true) => a.episodes.cmp(&b.episodes),
        (false, false) => a.best_goal_distance.total_cmp(&b.best_goal_distance),
        (true, false) => Ordering::Less,
        (false, true) => Ordering::Greater,
    };
    by_outcome.then(a.seed.cmp(&b.seed)).then_with(|| a.dir.cmp(&b.dir))
}

/// The median run of a group (docs/reference.md#median-run): the middle one of its
/// runs in [`rank`]'s order, the lower of the two middle ones for an even count.
pub fn median_run<'a>(runs: &[&'a RunOutcome]) -> Option<&'a RunOutcome> {
    let mut ranked = runs.to_vec();
    ranked.sort_by(|a, b| rank(a, b));
    ranked.get(ranked.len().saturating_sub(1) / 2).copied()
}

/// The run directories among `paths`: each is a run directory (it has a
/// config.toml) or a folder whose direct subfolders that are run directories are
/// taken, in name order.
pub fn find_runs(paths: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let mut runs = Vec::new();
    for p in paths {
        if p.join(CONFIG_FILE).is_file() {
            runs.push(p.clone());
            continue;
        }
        let entries = std::fs::read_dir(p).with_context(|| format!("{} is neither a run directory nor a folder of them", p.display())).or_bad_input()?;
        let mut found: Vec<PathBuf> = entries.filter_map(Result::ok).map(|e| e.path()).filter(|d| d.join(CONFIG_FILE).is_file()).collect();
        if found.is_empty() {
            return Err(bad_input(format!("{} is not a run directory (no {CONFIG_FILE}) and holds none", p.display())));
        }
        found.sort();
        runs.append(&mut found);
    }
    Ok(runs)
}

/// The runs of one env, method and preset, with their means over the runs that
/// reached the goal.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Group {
    pub env: EnvName,
    pub algo: Algo,
    pub preset: String,
    pub runs: usize,
    pub reached: usize,
    pub mean_episodes: Option<f64>,
    pub mean_generations: Option<f64>,
    pub mean_wall_s: Option<f64>,
    pub paper: Option<PaperResult>,
    /// The run directory of the group's [`median_run`]: the one Figs. 6-8 show.
    pub median_run: PathBuf,
}

fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

/// Groups runs by env, method and preset (in that order).
pub fn group(runs: &[RunOutcome]) -> Vec<(Group, Vec<&RunOutcome>)> {
    let mut by_key: BTreeMap<(EnvName, Algo, &str), Vec<&RunOutcome>> = BTreeMap::new();
    for r in runs {
        by_key.entry((r.env, r.algo, r.preset.as_str())).or_default().push(r);
    }
    by_key
        .into_iter()
        .map(|((env, algo, preset), members)| {
            let reached: Vec<&&RunOutcome> = members.iter().filter(|r| r.reached).collect();
            let g = Group {
                env,
                algo,
                preset: preset.to_string(),
                runs: members.len(),
                reached: reached.len(),
                mean_episodes: mean(reached.iter().map(|r| r.episodes as f64)),
                mean_generations: mean(reached.iter().map(|r| r.generations as f64)),
                mean_wall_s: mean(reached.iter().map(|r| r.wall_s)),
                paper: paper_result(env, algo),
                median_run: median_run(&members).expect("a group has runs").dir.clone(),
            };
            (g, members)
        })
        .collect()
}

/// Fig. 5's boxes for one env.
pub fn episode_boxes(groups: &[(Group, Vec<&RunOutcome>)], env: EnvName) -> Vec<EpisodesBox> {
    groups
        .iter()
        .filter(|(g, _)| g.env == env)
        .map(|(g, members)| EpisodesBox {
            label: vec![g.algo.label().to_string(), g.preset.clone(), format!("{} of {} reached", g.reached, g.runs)],
            reached: members.iter().filter(|r| r.reached).map(|r| r.episodes as f64).collect(),
            not_reached: members.iter().filter(|r| !r.reached).map(|r| r.episodes as f64).collect(),
            paper_mean: g.paper.map(|p| p.episodes),
        })
        .collect()
}

/// One panel of a row of Figs. 6-8: the archive after `generations` generations,
/// `pct`% of the run's, holding `bcs` BCs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ArchivePanel {
    pub pct: u32,
    pub generations: u32,
    pub bcs: usize,
}

/// One row of an env's Figs. 6-8: a group and the median run it shows.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ArchiveFigureRow {
    pub algo: Algo,
    pub preset: String,
    /// The text left of the row.
    pub label: Vec<String>,
    pub run: PathBuf,
    pub seed: u64,
    pub outcome: &'static str,
    /// The run's generations up to where it stopped: the panels' shares are of these.
    pub generations: u32,
    pub panels: Vec<ArchivePanel>,
}

/// The rows of `env`'s Figs. 6-8, one per group of the env in Table 1's order: each
/// group's median run's archive (archive.csv, up to where the run stopped). The
/// label names the preset where the env has several presets of the method.
pub fn archive_rows(groups: &[(Group, Vec<&RunOutcome>)], env: EnvName) -> anyhow::Result<Vec<(ArchiveRow, ArchiveFigureRow)>> {
    let of_env: Vec<&(Group, Vec<&RunOutcome>)> = groups.iter().filter(|(g, _)| g.env == env).collect();
    of_env
        .iter()
        .map(|(g, members)| {
            let run = median_run(members).expect("a group has runs");
            let points: Vec<ArchivePoint> = read_archive(&run.dir)?
                .into_iter()
                .filter(|e| e.generation < run.generations)
                .map(|e| ArchivePoint { xy: e.bc, generation: e.generation, improved: e.origin == Origin::RlImproved })
                .collect();
            let mut label = vec![g.algo.label().to_string()];
            if of_env.iter().filter(|(other, _)| other.algo == g.algo).count() > 1 {
                label.push(g.preset.clone());
            }
            label.extend([format!("seed {}", run.seed), match run.generations {
                1 => "1 generation".to_string(),
                n => format!("{n} generations"),
            }, run.outcome().to_string()]);
            let panels = ARCHIVE_SHARES_PCT
                .iter()
                .map(|&pct| {
                    let upto = generations_at_share(run.generations, pct);
                    ArchivePanel { pct, generations: upto, bcs: shown_after(&points, upto).len() }
                })
                .collect();
            let info = ArchiveFigureRow {
                algo: g.algo,
                preset: g.preset.clone(),
                label: label.clone(),
                run: run.dir.clone(),
                seed: run.seed,
                outcome: run.outcome(),
                generations: run.generations,
                panels,
            };
            Ok((ArchiveRow { label, spec: run.spec.clone(), points, generations: run.generations }, info))
        })
        .collect()
}

/// One env's figures, as results.json names them and results.md shows them.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EnvFigures {
    pub env: EnvName,
    /// Fig. 5.
    pub episodes_to_goal: PathBuf,
    /// Figs. 6-8, and what each of its rows shows.
    pub archive: PathBuf,
    pub archive_rows: Vec<ArchiveFigureRow>,
}

/// A `## ENV` section per env for results.md: its Fig. 5, its Figs. 6-8 and the median
/// run of each of their rows. Figures are linked by file name: they lie beside results.md.
pub fn figure_sections(figures: &[EnvFigures]) -> String {
    let name = |p: &Path| p.file_name().map_or_else(|| p.display().to_string(), |n| n.to_string_lossy().into_owned());
    let mut s = String::new();
    for f in figures {
        let _ = write!(
            s,
            "\n## {env}\n\nFig. 5, episodes to goal:\n\n![Fig. 5, {env}]({})\n\nFigs. 6-8, the archive of each group's median run after 20/40/60/80/100% of its generations:\n\n![Figs. 6-8, {env}]({})\n\n",
            name(&f.episodes_to_goal),
            name(&f.archive),
            env = f.env,
        );
        s.push_str("| row | method | preset | median run | seed | outcome | generations | generations shown (BCs) |\n");
        s.push_str("|---|---|---|---|---|---|---|---|\n");
        for (i, r) in f.archive_rows.iter().enumerate() {
            let shown: Vec<String> = r.panels.iter().map(|p| format!("{} ({})", p.generations, p.bcs)).collect();
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} |",
                i + 1,
                r.algo.label(),
                r.preset,
                r.run.display(),
                r.seed,
                r.outcome,
                r.generations,
                shown.join(", ")
            );
        }
    }
    s
}

fn or_dash(v: Option<f64>, f: impl Fn(f64) -> String) -> String {
    v.map_or("-".to_string(), f)
}

/// Table 1 as Markdown, ours beside the paper's, then a row per run.
pub fn markdown(groups: &[(Group, Vec<&RunOutcome>)]) -> String {
    let mut s = String::new();
    s.push_str("| env | method | preset | runs | reached | episodes to goal (generations), mean | wall s to goal, mean | paper: episodes (generations) | paper: wall s |\n");
    s.push_str("|---|---|---|---|---|---|---|---|---|\n");
    for (g, _) in groups {
        let ours = match (g.mean_episodes, g.mean_generations) {
            (Some(e), Some(n)) => format!("{e:.0} ({n:.1})"),
            _ => "-".to_string(),
        };
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {ours} | {} | {} | {} |",
            g.env,
            g.algo.label(),
            g.preset,
            g.runs,
            g.reached,
            or_dash(g.mean_wall_s, |w| format!("{w:.0}")),
            g.paper.map_or("-".to_string(), |p| format!("{:.0} ({:.1})", p.episodes, p.generations)),
            g.paper.map_or("-".to_string(), |p| format!("{:.0}", p.wall_s)),
        );
    }
    s.push_str("\n| run | env | method | preset | seed | outcome | generations | episodes | wall s | best goal distance | sims | RL step share |\n");
    s.push_str("|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    for r in groups.iter().flat_map(|(_, m)| m) {
        let outcome = if r.reached {
            "reached".to_string()
        } else if r.finished() {
            format!("not reached in {}", r.generation_limit)
        } else {
            "not reached yet (stopped or running)".to_string()
        };
        let sims = if r.sims[0] == r.sims[1] { r.sims[0].to_string() } else { format!("{}-{}", r.sims[0], r.sims[1]) };
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {outcome} | {} | {} | {:.0} | {:.2} | {sims} | {} |",
            r.dir.display(),
            r.env,
            r.algo.label(),
            r.preset,
            r.seed,
            r.generations,
            r.episodes,
            r.wall_s,
            r.best_goal_distance,
            or_dash(r.rl_step_share, |v| format!("{:.0}%", v * 100.0)),
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::run_dir::{GaMetrics, GenerationMetrics};
    use shared::config::RunSection;

    /// A run directory with a config and these (generation, reached, sims) lines:
    /// 50 episodes and 10 s a generation, 1 s of it in the learners; its archive.csv has
    /// two BCs a generation, the second improved by RL in an NS-RL run, and those of a
    /// generation in progress after them.
    fn run_dir(root: &Path, name: &str, algo: Algo, preset: &str, lines: &[(bool, usize)]) -> PathBuf {
        let dir = root.join(name);
        std::fs::create_dir_all(&dir).unwrap();
        let run = RunSection {
            run_id: "0000abcd".into(),
            env: EnvName::AntMaze,
            algo,
            preset: String::new(),
            seed: 1,
            generations: 5,
            success_threshold: 5.0,
            stop_at_goal: true,
            checkpoint_every: 10,
        };
        RunConfig::from_preset(run, preset.parse().unwrap()).save(&dir).unwrap();
        let mut text = String::new();
        for (g, &(reached, sims)) in lines.iter().enumerate() {
            let m = GenerationMetrics {
                generation: g as u32,
                episodes: 50 * (g as u64 + 1),
                wall_s: 10.0 * (g as f64 + 1.0),
                best_goal_distance: 20.0 - g as f64,
                reached,
                learner_s: 1.0,
                sims,
                ..GenerationMetrics::<GaMetrics>::default()
            };
            text += &serde_json::to_string(&m).unwrap();
            text.push('\n');
        }
        std::fs::write(dir.join(METRICS_FILE), text).unwrap();
        let second = if algo == Algo::NsRl { "rl-improved" } else { "ga-child" };
        let mut archive = format!("{}\n", shared::run_dir::ARCHIVE_HEADER);
        for g in 0..=lines.len() {
            let _ = writeln!(archive, "{g},0,{g},ga-child,0.5\n{g},1,{g},{second},0.5");
        }
        std::fs::write(dir.join(shared::run_dir::ARCHIVE_FILE), archive).unwrap();
        dir
    }

    /// A run of NS-GA on Ant-Maze as `RunOutcome::read` would give it.
    fn outcome(seed: u64, reached: bool, episodes: u64, best_goal_distance: f64) -> RunOutcome {
        RunOutcome {
            dir: PathBuf::from(format!("runs/seed-{seed}-{episodes}")),
            env: EnvName::AntMaze,
            algo: Algo::NsGa,
            preset: "paper".into(),
            seed,
            reached,
            generations: (episodes / 50) as u32,
            generation_limit: 1000,
            episodes,
            wall_s: 1.0,
            best_goal_distance,
            sims: [1, 1],
            rl_step_share: None,
            torn_line: None,
            spec: EnvName::AntMaze.spec(),
            episodes_by_generation: (1..=episodes / 50).map(|g| 50 * g).collect(),
        }
    }

    #[test]
    fn the_furthest_along_the_corridor_counts_the_generations_within_each_budget() {
        use crate::corridor::{at_budgets, table, AtBudget};
        let root = tempfile::tempdir().unwrap();
        // Generation g's BCs are (g, 0) and (g, 1): g along the first corridor; 50
        // episodes a generation; the archive also holds a generation in progress.
        let going = RunOutcome::read(&run_dir(root.path(), "going", Algo::NsGa, "paper", &[(false, 1); 3])).unwrap();
        let at = at_budgets(&going, &[40, 50, 120, 150, 200]).unwrap();
        assert_eq!(at, [AtBudget::NotRun, AtBudget::Furthest(0.0), AtBudget::Furthest(1.0), AtBudget::Furthest(2.0), AtBudget::NotRun]);
        let reached = RunOutcome::read(&run_dir(root.path(), "reached", Algo::NsGa, "paper", &[(false, 1), (true, 1)])).unwrap();
        assert_eq!(at_budgets(&reached, &[50, 100, 5000]).unwrap(), [AtBudget::Furthest(0.0), AtBudget::Goal, AtBudget::Goal]);
        let text = table(&[going, reached], &[100, 5000]).unwrap();
        assert!(text.lines().nth(2).unwrap().ends_with("| 1 | not reached yet | 3 | 150 | 1 | - |"), "{text}");
        assert!(text.lines().nth(3).unwrap().ends_with("| 1 | reached | 2 | 100 | goal | goal |"), "{text}");

        let mut push = RunOutcome::read(&root.path().join("going")).unwrap();
        push.spec = EnvName::AntPush.spec();
        assert!(shared::cli::is_bad_input(&at_budgets(&push, &[50]).unwrap_err()));
    }

    /// (seed, episodes) of the median run of these.
    fn median_of(runs: &[RunOutcome]) -> (u64, u64) {
        let refs: Vec<&RunOutcome> = runs.iter().collect();
        let m = median_run(&refs).unwrap();
        (m.seed, m.episodes)
    }

    #[test]
    fn the_median_run_ranks_reached_by_episodes_before_the_rest_by_distance() {
        // Reached first, by episodes: 300, 500, then the one that did not.
        assert_eq!(median_of(&[outcome(1, true, 500, 4.0), outcome(2, false, 50, 0.1), outcome(3, true, 300, 3.0)]), (1, 500));
        // Not reaching is worse than any reaching, whatever the episodes: 900, then 0.1 and 0.2 away.
        assert_eq!(median_of(&[outcome(1, false, 100, 0.2), outcome(2, true, 900, 4.0), outcome(3, false, 100, 0.1)]), (3, 100));
        // None reached: by best distance, closest first.
        assert_eq!(median_of(&[outcome(1, false, 50, 5.0), outcome(2, false, 50, 2.0), outcome(3, false, 50, 9.0)]), (1, 50));
        // One run is its own median; none has none.
        assert_eq!(median_of(&[outcome(7, false, 50, 1.0)]), (7, 50));
        assert!(median_run(&[]).is_none());
    }

    #[test]
    fn the_median_run_of_an_even_count_is_the_lower_and_ties_go_by_seed() {
        assert_eq!(median_of(&[outcome(1, true, 400, 1.0), outcome(2, true, 100, 1.0), outcome(3, true, 300, 1.0), outcome(4, true, 200, 1.0)]), (4, 200));
        // Reached 100, 200, then not reached 1.0, 3.0 away: the lower middle is 200.
        assert_eq!(median_of(&[outcome(1, false, 50, 3.0), outcome(2, true, 200, 1.0), outcome(3, false, 50, 1.0), outcome(4, true, 100, 1.0)]), (2, 200));
        // Of one that reached and one that did not, the one that reached.
        assert_eq!(median_of(&[outcome(1, false, 50, 0.5), outcome(2, true, 900, 1.0)]), (2, 900));
        // Equal episodes: by seed, 3, 5, 7, and for two the lower seed.
        assert_eq!(median_of(&[outcome(7, true, 300, 1.0), outcome(3, true, 300, 2.0), outcome(5, true, 300, 3.0)]), (5, 300));
        assert_eq!(median_of(&[outcome(7, true, 300, 1.0), outcome(3, true, 300, 2.0)]), (3, 300));
        assert_eq!(median_of(&[outcome(9, false, 50, 2.0), outcome(4, false, 60, 2.0)]), (4, 60));
    }

    #[test]
    fn archive_rows_show_each_groups_median_run_up_to_where_it_stopped() {
        let root = tempfile::tempdir().unwrap();
        // NS-GA paper: the one that reached in 1 generation is the lower median of two.
        let ga_fast = run_dir(root.path(), "ga-a", Algo::NsGa, "paper", &[(true, 1)]);
        run_dir(root.path(), "ga-b", Algo::NsGa, "paper", &[(false, 1), (true, 1)]);
        // NS-RL in two presets: one reached in its second generation (its archive goes
        // on past it), one still going after 3 of its 5.
        let rl_paper = run_dir(root.path(), "rl-p", Algo::NsRl, "paper", &[(false, 1), (true, 1), (true, 1)]);
        let rl_authors = run_dir(root.path(), "rl-a", Algo::NsRl, "authors-code", &[(false, 1); 3]);
        let runs: Vec<RunOutcome> = find_runs(&[root.path().to_path_buf()]).unwrap().iter().map(|d| RunOutcome::read(d).unwrap()).collect();
        let groups = group(&runs);
        assert_eq!(groups.iter().map(|(g, _)| g.median_run.clone()).collect::<Vec<_>>(), [ga_fast.clone(), rl_authors.clone(), rl_paper.clone()]);
        let rows = archive_rows(&groups, EnvName::AntMaze).unwrap();
        assert!(archive_rows(&groups, EnvName::AntFall).unwrap().is_empty());
        let labels: Vec<Vec<String>> = rows.iter().map(|(r, _)| r.label.clone()).collect();
        assert_eq!(
            labels,
            [
                vec!["NS-GA", "seed 1", "1 generation", "reached"],
                vec!["NS-RL", "authors-code", "seed 1", "3 generations", "not reached yet"],
                vec!["NS-RL", "paper", "seed 1", "2 generations", "reached"],
            ]
        );
        let (ga, authors, paper) = (&rows[0].1, &rows[1].1, &rows[2].1);
        assert_eq!((ga.run.as_path(), authors.run.as_path(), paper.run.as_path()), (ga_fast.as_path(), rl_authors.as_path(), rl_paper.as_path()));
        let shown = |r: &ArchiveFigureRow| r.panels.iter().map(|p| (p.generations, p.bcs)).collect::<Vec<_>>();
        assert_eq!(shown(ga), [(1, 2); 5]);
        assert_eq!(shown(authors), [(1, 2), (2, 4), (2, 4), (3, 6), (3, 6)]);
        assert_eq!(shown(paper), [(1, 2), (1, 2), (2, 4), (2, 4), (2, 4)]);
        // Only the generations the run counts, the second BC of each improved in NS-RL.
        let (points, generations) = (&rows[2].0.points, rows[2].0.generations);
        assert_eq!((points.len(), generations), (4, 2));
        assert_eq!(points.iter().filter(|p| p.improved).count(), 2);
        assert!(rows[0].0.points.iter().all(|p| !p.improved));

        let sections = figure_sections(&[EnvFigures {
            env: EnvName::AntMaze,
            episodes_to_goal: root.path().join("episodes_to_goal_ant-maze.png"),
            archive: root.path().join("archive_ant-maze.png"),
            archive_rows: rows.into_iter().map(|(_, info)| info).collect(),
        }]);
        assert!(sections.contains("\n## ant-maze\n"), "{sections}");
        assert!(sections.contains("![Figs. 6-8, ant-maze](archive_ant-maze.png)") && sections.contains("(episodes_to_goal_ant-maze.png)"), "{sections}");
        assert!(sections.contains(&format!("| 2 | NS-RL | authors-code | {} | 1 | not reached yet | 3 | 1 (2), 2 (4), 2 (4), 3 (6), 3 (6) |", rl_authors.display())), "{sections}");

        // A median run without its archive is bad input, naming the file.
        std::fs::remove_file(ga_fast.join(shared::run_dir::ARCHIVE_FILE)).unwrap();
        let err = archive_rows(&groups, EnvName::AntMaze).unwrap_err();
        assert!(shared::cli::is_bad_input(&err) && format!("{err:#}").contains("archive.csv"), "{err:#}");
    }

    #[test]
    fn a_run_counts_up_to_the_generation_that_first_reached_the_goal() {
        let root = tempfile::tempdir().unwrap();
        let dir = run_dir(root.path(), "a", Algo::NsRl, "paper", &[(false, 1), (false, 2), (true, 2), (true, 2)]);
        let r = RunOutcome::read(&dir).unwrap();
        assert!(r.reached && r.finished());
        assert_eq!((r.generations, r.episodes, r.wall_s, r.best_goal_distance), (3, 150, 30.0, 18.0));
        assert_eq!(r.sims, [1, 2]);
        assert_eq!(r.rl_step_share, Some(0.1));

        let stopped = RunOutcome::read(&run_dir(root.path(), "b", Algo::NsGa, "paper", &[(false, 1), (false, 1)])).unwrap();
        assert!(!stopped.reached && !stopped.finished());
        assert_eq!((stopped.generations, stopped.rl_step_share), (2, None));
        let limit = RunOutcome::read(&run_dir(root.path(), "c", Algo::NsGa, "paper", &[(false, 1); 5])).unwrap();
        assert!(!limit.reached && limit.finished());
    }

    #[test]
    fn groups_average_the_runs_that_reached_and_sit_beside_the_paper() {
        let root = tempfile::tempdir().unwrap();
        run_dir(root.path(), "rl-1", Algo::NsRl, "paper", &[(false, 1), (true, 1)]);
        run_dir(root.path(), "rl-2", Algo::NsRl, "paper", &[(false, 1), (false, 1), (false, 1), (true, 1)]);
        run_dir(root.path(), "rl-3", Algo::NsRl, "paper", &[(false, 1); 5]);
        run_dir(root.path(), "ga-1", Algo::NsGa, "authors-code", &[(true, 1)]);
        std::fs::create_dir(root.path().join("not-a-run")).unwrap();
        let dirs = find_runs(&[root.path().to_path_buf()]).unwrap();
        assert_eq!(dirs.len(), 4, "{dirs:?}");
        let runs: Vec<RunOutcome> = dirs.iter().map(|d| RunOutcome::read(d).unwrap()).collect();
        let groups = group(&runs);
        assert_eq!(groups.len(), 2);
        let (ga, rl) = (&groups[0].0, &groups[1].0);
        assert_eq!((ga.algo, ga.preset.as_str(), ga.runs, ga.reached), (Algo::NsGa, "authors-code", 1, 1));
        assert_eq!((rl.algo, rl.runs, rl.reached), (Algo::NsRl, 3, 2));
        assert_eq!((rl.mean_episodes, rl.mean_generations, rl.mean_wall_s), (Some(150.0), Some(3.0), Some(30.0)));
        assert_eq!(rl.paper.unwrap().episodes, 26_856.0);
        assert_eq!(ga.paper.unwrap().generations, 665.8);

        let boxes = episode_boxes(&groups, EnvName::AntMaze);
        assert_eq!(boxes[1].reached, [100.0, 200.0]);
        assert_eq!(boxes[1].not_reached, [250.0]);
        assert_eq!(boxes[1].label, ["NS-RL", "paper", "2 of 3 reached"]);
        assert!(episode_boxes(&groups, EnvName::AntFall).is_empty());

        let table = markdown(&groups);
        assert!(table.contains("| ant-maze | NS-RL | paper | 3 | 2 | 150 (3.0) | 30 | 26856 (447.6) | 19985 |"), "{table}");
        assert!(table.contains("| not reached in 5 | 5 | 250 |"), "{table}");
    }

    #[test]
    fn table_1_has_every_env_and_method_once() {
        for env in EnvName::ALL {
            for method in ["NS-GA", "NS-LC", "NS-ES", "NS-RL"] {
                let rows: Vec<_> = TABLE_1.iter().filter(|p| p.env == env && p.method == method).collect();
                assert_eq!(rows.len(), 1, "{env} {method}");
                // Each method's generations are its episodes over its episodes per generation.
                let per_generation = match method {
                    "NS-ES" => 100.0,
                    "NS-RL" => 60.0,
                    _ => 50.0,
                };
                assert!((rows[0].episodes / rows[0].generations - per_generation).abs() < 0.1, "{env} {method}");
            }
        }
    }

    #[test]
    fn bad_run_directories_are_refused_with_their_name() {
        let root = tempfile::tempdir().unwrap();
        let err = find_runs(&[root.path().join("missing")]).unwrap_err();
        assert!(format!("{err:#}").contains("missing") && shared::cli::is_bad_input(&err), "{err:#}");
        let empty = root.path().join("empty");
        std::fs::create_dir(&empty).unwrap();
        let err = find_runs(&[empty]).unwrap_err();
        assert!(format!("{err:#}").contains("holds none") && shared::cli::is_bad_input(&err), "{err:#}");
        let dir = run_dir(root.path(), "bad", Algo::NsGa, "paper", &[(false, 1)]);
        std::fs::write(dir.join(METRICS_FILE), "{\"generation\":0}\nnot json\n").unwrap();
        let err = RunOutcome::read(&dir).unwrap_err();
        assert!(format!("{err:#}").contains("line 1"), "{err:#}");
        assert!(shared::cli::is_bad_input(&err));
        std::fs::write(dir.join(METRICS_FILE), "").unwrap();
        assert!(format!("{:#}", RunOutcome::read(&dir).unwrap_err()).contains("no generation"));
        std::fs::remove_file(dir.join(METRICS_FILE)).unwrap();
        assert!(shared::cli::is_bad_input(&RunOutcome::read(&dir).unwrap_err()));
        assert!(shared::cli::is_bad_input(&RunOutcome::read(&root.path().join("empty")).unwrap_err()));
    }

    #[test]
    fn a_torn_last_line_is_left_out_and_a_bad_middle_one_refused() {
        let root = tempfile::tempdir().unwrap();
        let dir = run_dir(root.path(), "torn", Algo::NsGa, "paper", &[(false, 1), (false, 1), (false, 1)]);
        let metrics = dir.join(METRICS_FILE);
        let whole = std::fs::read_to_string(&metrics).unwrap();
        let lines: Vec<&str> = whole.lines().collect();
        // Cut in the third line, or a crash's tail of zeros after the second.
        for torn in [format!("{}\n{}\n{}", lines[0], lines[1], &lines[2][..20]), format!("{}\n{}\n\0\0\0\0", lines[0], lines[1])] {
            std::fs::write(&metrics, &torn).unwrap();
            let r = RunOutcome::read(&dir).unwrap();
            assert_eq!((r.generations, r.episodes, r.torn_line), (2, 100, Some(3)), "{torn:?}");
        }
        // A whole last line without its newline is still a line.
        std::fs::write(&metrics, whole.trim_end()).unwrap();
        assert_eq!(RunOutcome::read(&dir).unwrap().torn_line, None);
        assert_eq!(RunOutcome::read(&dir).unwrap().generations, 3);
        // The same cut line in the middle, or ended by its newline, is damage.
        for bad in [format!("{}\n{}\n{}\n", lines[0], &lines[1][..20], lines[2]), format!("{}\n{}\n", lines[0], &lines[1][..20])] {
            std::fs::write(&metrics, &bad).unwrap();
            let err = RunOutcome::read(&dir).unwrap_err();
            assert!(shared::cli::is_bad_input(&err) && format!("{err:#}").contains("line 2"), "{err:#}");
        }
    }
}
