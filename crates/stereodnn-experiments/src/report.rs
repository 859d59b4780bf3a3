//! `table.md` and the chart of an experiment's results.

use crate::results::ExperimentResults;
use crate::spec::ExperimentKind;
use std::fmt::Write;
use stereodnn_viz::chart::{BarChart, Panel, SERIES_COLOURS};

const LOSSES: [&str; 3] = ["lidar", "photo", "lidar+photo"];

fn models_in_order(res: &ExperimentResults) -> Vec<String> {
    let mut v: Vec<String> = Vec::new();
    for a in &res.arms {
        if !v.contains(&a.model) {
            v.push(a.model.clone());
        }
    }
    v
}

fn find<'a>(res: &'a ExperimentResults, model: &str, loss: &str) -> Option<&'a crate::ArmResult> {
    res.arms.iter().find(|a| a.model == model && a.loss == loss)
}

fn pct(v: Option<f64>) -> String {
    v.map_or("–".into(), |x| format!("{x:.1} %"))
}

/// The Markdown tables of `res`: a pivot in the layout of the paper's table, then every arm in detail.
pub fn table_markdown(res: &ExperimentResults) -> String {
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
            for m in models_in_order(res) {
                let cell = |l: &str| {
                    find(res, &m, l)
                        .map_or("–".into(), |a| format!("{:.1} % / {:.2} px", a.val.d1_pct, a.val.epe_px))
                };
                let paper = |l: &str| pct(find(res, &m, l).and_then(|a| a.paper_d1_pct));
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
    let _ = writeln!(
        s,
        "| arm | weights | D1-all | EPE (px) | untrained D1-all | final loss | s/step | paper D1-all |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
    for a in &res.arms {
        let _ = writeln!(
            s,
            "| {} | {} | {:.2} % | {:.3} | {:.1} % | {} | {:.3} | {} |",
            a.name,
            a.params,
            a.val.d1_pct,
            a.val.epe_px,
            a.untrained.d1_pct,
            a.final_loss.map_or("–".into(), |l| format!("{l:.4}")),
            a.step_s,
            pct(a.paper_d1_pct)
        );
    }
    if let Some(t) = &res.topdown {
        let _ = writeln!(s, "\n![top-down comparison]({t})");
    }
    let _ = writeln!(s, "\n![chart](chart.png)");
    s
}

/// The bar chart of `res`: D1-all and EPE panels; supervision and mono-vs-stereo group by model with one
/// bar per loss, the architecture ablation has one bar per preset beside the paper's D1-all.
pub fn chart_for(res: &ExperimentResults) -> BarChart {
    let title = format!("{}: D1-ALL AND EPE ON THE HELD-OUT SET", res.experiment);
    match res.experiment {
        ExperimentKind::Architecture => {
            let groups: Vec<String> = res.arms.iter().map(|a| a.model.clone()).collect();
            let d1 = res.arms.iter().map(|a| vec![Some(a.val.d1_pct), a.paper_d1_pct]).collect();
            let epe = res.arms.iter().map(|a| vec![Some(a.val.epe_px), None]).collect();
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
            let models = models_in_order(res);
            let losses: Vec<&str> =
                LOSSES.iter().copied().filter(|l| res.arms.iter().any(|a| a.loss == *l)).collect();
            let panel = |label: &str, f: &dyn Fn(&crate::ArmResult) -> f64| Panel {
                label: label.into(),
                values: models
                    .iter()
                    .map(|m| losses.iter().map(|l| find(res, m, l).map(f)).collect())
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
                panels: vec![panel("D1-all (%)", &|a| a.val.d1_pct), panel("EPE (px)", &|a| a.val.epe_px)],
            }
        }
    }
}
