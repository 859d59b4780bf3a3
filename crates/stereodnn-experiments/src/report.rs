//! `table.md` and the chart of an experiment's results.
//!
//! A one-seed experiment's table is the one of the committed small-budget runs, cell for cell. With
//! several seeds every cell is `mean ± sample standard deviation` over the seeds (n stated in the
//! budget line) and a per-seed table follows; with real pairs a column and a table of their D1
//! are added, with OpenCV SGBM as a reference row when its scores were given.

use crate::results::{summarize, ArmSummary, ExperimentResults, Spread};
use crate::spec::ExperimentKind;
use std::fmt::Write;
use stereodnn_viz::chart::{BarChart, Panel, SERIES_COLOURS};

const LOSSES: [&str; 3] = ["lidar", "photo", "lidar+photo"];

fn models_in_order(rows: &[ArmSummary]) -> Vec<String> {
    let mut v: Vec<String> = Vec::new();
    for a in rows {
        if !v.contains(&a.model) {
            v.push(a.model.clone());
        }
    }
    v
}

fn find<'a>(rows: &'a [ArmSummary], model: &str, loss: &str) -> Option<&'a ArmSummary> {
    rows.iter().find(|a| a.model == model && a.loss == loss)
}

fn pct(v: Option<f64>) -> String {
    v.map_or("–".into(), |x| format!("{x:.1} %"))
}

/// `mean ± std` with `digits` decimals (the mean alone for one run), then `unit`.
fn spread(s: &Spread, digits: usize, unit: &str) -> String {
    if s.n > 1 {
        format!("{:.digits$} ± {:.digits$}{unit}", s.mean, s.std)
    } else {
        format!("{:.digits$}{unit}", s.mean)
    }
}

fn seeds_line(res: &ExperimentResults, n: usize) -> String {
    if res.seeds.is_empty() {
        return String::new();
    }
    let list: Vec<String> = res.seeds.iter().map(u64::to_string).collect();
    format!(
        "Seeds: {} (initial weights and data order; every cell is mean ± sample standard deviation \
         over the n = {n} seeds).\n\n",
        list.join(", ")
    )
}

/// The common starts, when the arms had them (their "untrained" column is then the start's score).
fn starts_line(res: &ExperimentResults) -> String {
    let Some(starts) = res.budget["starts"].as_array() else { return String::new() };
    let list: Vec<String> = starts
        .iter()
        .map(|s| {
            format!("{} from `{}`", s["model"].as_str().unwrap_or("?"), s["weights"].as_str().unwrap_or("?"))
        })
        .collect();
    format!(
        "Starts: {}; the other networks from random weights. The \"untrained\" column scores each arm's \
         start.\n\n",
        list.join(", ")
    )
}

fn real_lines(res: &ExperimentResults) -> String {
    let Some(pairs) = res.budget["real_pairs"].as_array() else { return String::new() };
    let list: Vec<String> = pairs
        .iter()
        .map(|p| format!("{} (D = {})", p["name"].as_str().unwrap_or("?"), p["max_disp_px"]))
        .collect();
    format!(
        "Real pairs: {}. Each arm's final weights, raw network output (no refinement): stereo nets on the \
         runtime at the pair's D with its default readout (ML-argmax at its trained D), the mono net at \
         its trained D; KITTI D1-all with the devkit's background interpolation, as `stereodnn score`; \
         \"real D1\" is the mean over the pairs.\n\n",
        list.join(", ")
    )
}

/// The Markdown tables of `res`: a pivot in the layout of the paper's table, then every arm in detail.
pub fn table_markdown(res: &ExperimentResults) -> String {
    let rows = summarize(&res.arms);
    let n = rows.iter().map(|r| r.d1_pct.n).max().unwrap_or(1);
    let has_real = rows.iter().any(|r| r.real_d1_pct.is_some());
    let mut s = String::new();
    let b = &res.budget;
    let _ = writeln!(s, "# Experiment: {}\n", res.experiment);
    let _ = writeln!(
        s,
        "Budget per arm: {} steps, batch {}, crops {}, D = {} px, Adam lr {} ({}), seed {}; held-out pairs: {}; \
         E_lidar target: {}. Data: `{}`. Machine: {}. Total wall clock: {:.0} s.\n",
        b["steps"],
        b["batch_size"],
        b["crop"],
        b["max_disp_px"],
        b["lr"],
        b["schedule"].as_str().unwrap_or(""),
        b["seed"],
        b["val_count"],
        b["supervision_target"].as_str().unwrap_or(""),
        b["data"],
        res.machine,
        res.total_s
    );
    s += &seeds_line(res, n);
    s += &starts_line(res);
    s += &real_lines(res);
    let _ = writeln!(
        s,
        "D1-all (% of truth pixels with error > 3 px and > 5 %) and EPE (px) of the left disparity after the last \
         step, on the held-out set; the paper's column is D1-all on KITTI 2015 (only the ordering is comparable).\n"
    );
    match res.experiment {
        ExperimentKind::Supervision | ExperimentKind::MonoVsStereo => {
            let _ = writeln!(
                s,
                "| model | lidar | photo | lidar+photo | paper: lidar | paper: photo | paper: lidar+photo |"
            );
            let _ = writeln!(s, "|---|---|---|---|---|---|---|");
            for m in models_in_order(&rows) {
                let cell = |l: &str| {
                    find(&rows, &m, l).map_or("–".into(), |a| {
                        format!("{} / {}", spread(&a.d1_pct, 1, " %"), spread(&a.epe_px, 2, " px"))
                    })
                };
                let paper = |l: &str| pct(find(&rows, &m, l).and_then(|a| a.paper_d1_pct));
                let _ = writeln!(
                    s,
                    "| {m} | {} | {} | {} | {} | {} | {} |",
                    cell("lidar"),
                    cell("photo"),
                    cell("lidar+photo"),
                    paper("lidar"),
                    paper("photo"),
                    paper("lidar+photo")
                );
            }
            let _ = writeln!(s, "\nCells: D1-all / EPE.\n");
        }
        ExperimentKind::Architecture => {}
    }
    let real_head = if has_real { " real D1 |" } else { "" };
    let real_rule = if has_real { "---|" } else { "" };
    let _ = writeln!(
        s,
        "| arm | weights | D1-all | EPE (px) |{real_head} untrained D1-all | final loss | s/step | paper D1-all |"
    );
    let _ = writeln!(s, "|---|---|---|---|{real_rule}---|---|---|---|");
    for a in &rows {
        let real = if has_real {
            format!(" {} |", a.real_d1_pct.as_ref().map_or("–".into(), |r| spread(r, 2, " %")))
        } else {
            String::new()
        };
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} |{real} {} | {} | {} | {} |",
            a.name,
            a.params,
            spread(&a.d1_pct, 2, " %"),
            spread(&a.epe_px, 3, ""),
            spread(&a.untrained_d1_pct, 1, " %"),
            a.final_loss.as_ref().map_or("–".into(), |l| spread(l, 4, "")),
            spread(&a.step_s, 3, ""),
            pct(a.paper_d1_pct)
        );
    }
    if has_real {
        s += &real_table(res, &rows);
    }
    if n > 1 {
        s += &per_seed_table(res, has_real);
    }
    if let Some(t) = &res.topdown {
        let _ = writeln!(s, "\n![top-down comparison]({t})");
    }
    let _ = writeln!(s, "\n![chart](chart.png)");
    s
}

/// Each real pair's D1-all per arm (mean ± std over the seeds), the SGBM row below when given.
fn real_table(res: &ExperimentResults, rows: &[ArmSummary]) -> String {
    let mut s = String::new();
    let Some(first) = rows.iter().find(|r| !r.real_pairs.is_empty()) else { return s };
    let names: Vec<&str> = first.real_pairs.iter().map(|p| p.pair.as_str()).collect();
    let _ = writeln!(s, "\nReal pairs, D1-all (%):\n");
    let _ = writeln!(s, "| arm | {} | mean | held-out D1-all |", names.join(" | "));
    let _ = writeln!(s, "|---|{}---|---|", "---|".repeat(names.len()));
    for r in rows {
        let cells: Vec<String> = names
            .iter()
            .map(|n| {
                r.real_pairs.iter().find(|p| p.pair == *n).map_or("–".into(), |p| spread(&p.d1_pct, 1, ""))
            })
            .collect();
        let mean = r.real_d1_pct.as_ref().map_or("–".into(), |m| spread(m, 2, ""));
        let _ = writeln!(s, "| {} | {} | {mean} | {} |", r.name, cells.join(" | "), spread(&r.d1_pct, 2, ""));
    }
    match &res.sgbm {
        Some(g) => {
            let cells: Vec<String> = names
                .iter()
                .map(|n| {
                    g.scores
                        .pairs
                        .iter()
                        .find(|p| p.pair == *n)
                        .map_or("–".into(), |p| format!("{:.1}", p.d1_pct))
                })
                .collect();
            let _ = writeln!(
                s,
                "| SGBM (OpenCV, reference) | {} | {:.2} | – |",
                cells.join(" | "),
                g.scores.mean_d1_pct
            );
            let _ = writeln!(s, "\nSGBM: `{}` (scripts/real_validation.py --json).", g.source.display());
        }
        None => {
            let _ = writeln!(
                s,
                "\nNo SGBM row: OpenCV runs in Python; give `--sgbm-json F` written by \
                 `scripts/real_validation.py --json F` to add it."
            );
        }
    }
    s
}

fn per_seed_table(res: &ExperimentResults, has_real: bool) -> String {
    let mut s = String::new();
    let (head, rule) = if has_real { (" real D1 |", "---|") } else { ("", "") };
    let _ = writeln!(s, "\nPer seed:\n");
    let _ = writeln!(s, "| arm | seed | D1-all | EPE (px) |{head} final loss | s/step |");
    let _ = writeln!(s, "|---|---|---|---|{rule}---|---|");
    for a in &res.arms {
        let real = if has_real {
            format!(" {} |", a.real.as_ref().map_or("–".into(), |r| format!("{:.2} %", r.mean_d1_pct)))
        } else {
            String::new()
        };
        let _ = writeln!(
            s,
            "| {} | {} | {:.2} % | {:.3} |{real} {} | {:.3} |",
            a.name,
            a.seed.map_or("–".into(), |v| v.to_string()),
            a.val.d1_pct,
            a.val.epe_px,
            a.final_loss.map_or("–".into(), |l| format!("{l:.4}")),
            a.step_s
        );
    }
    s
}

/// The bar chart of `res` (means over the seeds): D1-all and EPE panels; supervision and
/// mono-vs-stereo group by model with one bar per loss, the architecture ablation has one bar per
/// preset beside the paper's D1-all.
pub fn chart_for(res: &ExperimentResults) -> BarChart {
    let rows = summarize(&res.arms);
    let title = format!("{}: D1-ALL AND EPE ON THE HELD-OUT SET", res.experiment);
    match res.experiment {
        ExperimentKind::Architecture => {
            let groups: Vec<String> = rows.iter().map(|a| a.model.clone()).collect();
            let d1 = rows.iter().map(|a| vec![Some(a.d1_pct.mean), a.paper_d1_pct]).collect();
            let epe = rows.iter().map(|a| vec![Some(a.epe_px.mean), None]).collect();
            BarChart {
                title,
                groups,
                series: vec![
                    ("this run (lidar+photo)".into(), SERIES_COLOURS[2]),
                    ("paper, KITTI".into(), [170, 170, 170]),
                ],
                panels: vec![
                    Panel { label: "D1-all (%)".into(), values: d1 },
                    Panel { label: "EPE (px)".into(), values: epe },
                ],
            }
        }
        _ => {
            let models = models_in_order(&rows);
            let losses: Vec<&str> =
                LOSSES.iter().copied().filter(|l| rows.iter().any(|a| a.loss == *l)).collect();
            let panel = |label: &str, f: &dyn Fn(&ArmSummary) -> f64| Panel {
                label: label.into(),
                values: models
                    .iter()
                    .map(|m| losses.iter().map(|l| find(&rows, m, l).map(f)).collect())
                    .collect(),
            };
            BarChart {
                title,
                groups: models.clone(),
                series: losses
                    .iter()
                    .map(|l| {
                        let k = LOSSES.iter().position(|x| x == l).unwrap_or(0);
                        (l.to_string(), SERIES_COLOURS[k])
                    })
                    .collect(),
                panels: vec![panel("D1-all (%)", &|a| a.d1_pct.mean), panel("EPE (px)", &|a| a.epe_px.mean)],
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The committed small-budget runs (docs/experiments) are what this report makes of their
    /// results.json, to the byte: the one-seed format is unchanged.
    #[test]
    fn committed_tables_are_reproduced_from_their_results() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/experiments");
        for kind in ExperimentKind::ALL {
            let dir = root.join(kind.name());
            let json = std::fs::read(dir.join("results.json")).unwrap();
            let res: ExperimentResults = serde_json::from_slice(&json).unwrap();
            let table = std::fs::read_to_string(dir.join("table.md")).unwrap();
            assert_eq!(table_markdown(&res), table, "{kind}");
        }
    }

    #[test]
    fn several_seeds_give_mean_and_spread_cells() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/experiments");
        let json = std::fs::read(root.join("mono-vs-stereo/results.json")).unwrap();
        let mut res: ExperimentResults = serde_json::from_slice(&json).unwrap();
        // Two seeds of each arm: the committed D1 and that + 2 points (mean + 1, std √2).
        let mut arms = Vec::new();
        for (k, a) in res.arms.iter().enumerate() {
            for (s, extra) in [(42, 0.0), (43, 2.0)] {
                let mut b = a.clone();
                b.seed = Some(s);
                b.val.d1_pct += extra;
                b.run_dir = format!("runs/{k}/seed-{s}");
                arms.push(b);
            }
        }
        res.arms = arms;
        res.seeds = vec![42, 43];
        let t = table_markdown(&res);
        assert!(t.contains("n = 2 seeds"), "{t}");
        let tiny = &res.arms[6];
        assert_eq!(tiny.name, "tiny/lidar+photo");
        let want = format!("| {:.1} ± 1.4 % / {:.2} ± 0.00 px |", tiny.val.d1_pct + 1.0, tiny.val.epe_px);
        assert!(t.contains(&want), "{want} in\n{t}");
        assert!(t.contains("Per seed:") && t.contains("| tiny/lidar+photo | 43 |"), "{t}");
        assert!(!t.contains("real D1"), "{t}");
    }
}
