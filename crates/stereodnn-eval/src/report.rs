//! The dataset's table (a row per model), `metrics.json`, the per-image CSV and the index page.

use crate::outputs::{create_dir, file_stem_for, ImageWriter};
use crate::result::{ImageResult, ModelReport, Protocol};
use crate::EvalError;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::Path;
use stereodnn_data::StereoDataset;
use stereodnn_metrics::{RegionSummary, Summary};

/// How many of the worst images the index page shows per model.
pub const WORST_SHOWN: usize = 10;

/// The outcome of every model on one dataset.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalReport {
    /// Dataset name.
    pub dataset: String,
    /// Conventions used.
    pub protocol: Protocol,
    /// The metric images are ranked by.
    pub ranked_by: &'static str,
    /// One report per model, in the order given.
    pub models: Vec<ModelReport>,
    /// How the predictions were made, as the caller states it, so that a `metrics.json` says what
    /// it measured; left out of the JSON when nothing is stated.
    #[serde(skip_serializing_if = "Inference::is_unstated")]
    pub inference: Inference,
}

/// How an evaluation's predictions were made; each is left out of the JSON when not stated (the
/// evaluation library runs whatever closure it is given and cannot know).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct Inference {
    /// The soft-argmax readout of the networks that have one (e.g. "full soft argmax").
    #[serde(skip_serializing_if = "Option::is_none")]
    pub readout: Option<String>,
    /// The post-filter of the disparity ("none" when there is none).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub refinement: Option<String>,
}

impl Inference {
    /// Whether no setting was stated (compared with the default, so that a setting added later
    /// cannot be dropped from the JSON by a field list here).
    pub fn is_unstated(&self) -> bool {
        *self == Self::default()
    }
}

fn num(v: Option<f64>, decimals: usize) -> String {
    v.map_or_else(|| "-".to_string(), |v| format!("{v:.decimals$}"))
}

/// `0.5` as "1/2", `1.5` as "1.5×": how --downscale and --scale were written.
pub fn scale_label(scale: f64) -> String {
    let n = (1.0 / scale).round();
    if scale < 1.0 && (1.0 / scale - n).abs() < 1e-9 {
        format!("1/{n}")
    } else {
        format!("{}×", (scale * 1000.0).round() / 1000.0)
    }
}

/// A plain-text table: first column left-aligned, the others right-aligned.
fn render(header: &[&str], rows: &[Vec<String>]) -> String {
    let mut widths: Vec<usize> = header.iter().map(|h| h.chars().count()).collect();
    for row in rows {
        for (w, cell) in widths.iter_mut().zip(row) {
            *w = (*w).max(cell.chars().count());
        }
    }
    let line = |cells: &mut dyn Iterator<Item = &str>| {
        let mut s = String::new();
        for (i, (cell, w)) in cells.zip(&widths).enumerate() {
            if i == 0 {
                let _ = write!(s, "{cell:<w$}");
            } else {
                let _ = write!(s, "  {cell:>w$}");
            }
        }
        s.push('\n');
        s
    };
    let mut out = line(&mut header.iter().copied());
    for row in rows {
        out.push_str(&line(&mut row.iter().map(String::as_str)));
    }
    out
}

fn region(s: &Summary, noc: bool) -> Option<&RegionSummary> {
    if noc {
        s.noc.as_ref()
    } else {
        Some(&s.all)
    }
}

/// The cells of one table row, after the model's name.
type Cells = fn(&RegionSummary) -> Vec<String>;

const MB_HEADER: [&str; 7] = ["model", "bad-0.5%", "bad-1%", "bad-2%", "bad-4%", "invalid%", "avgerr px"];

fn mb_cells(r: &RegionSummary) -> Vec<String> {
    vec![
        num(r.mb_bad_0_5_pct, 2),
        num(r.mb_bad_1_pct, 2),
        num(r.mb_bad_2_pct, 2),
        num(r.mb_bad_4_pct, 2),
        num(r.mb_invalid_pct, 2),
        num(r.mb_avgerr_px, 3),
    ]
}

const DENSE_HEADER: [&str; 6] = ["model", "EPE px", "bad-1%", "bad-3%", "D1-all%", "density%"];

fn dense_cells(r: &RegionSummary) -> Vec<String> {
    vec![
        num(r.epe_px, 3),
        num(r.bad_1_pct, 2),
        num(r.bad_3_pct, 2),
        num(r.d1_all_pct, 2),
        num(r.density_pct, 2),
    ]
}

impl EvalReport {
    /// Bundles the models' reports (all of one dataset and protocol).
    pub fn new(models: Vec<ModelReport>) -> Result<Self, EvalError> {
        let first = models.first().ok_or_else(|| EvalError::Config("no model was evaluated".into()))?;
        let (dataset, protocol) = (first.dataset.clone(), first.protocol);
        if models.iter().any(|m| m.dataset != dataset || m.protocol != protocol) {
            return Err(EvalError::Config(
                "all models of a report must share the dataset and protocol".into(),
            ));
        }
        // One page ranks every model by one value: the truth's, or the photometric error.
        if models.iter().any(|m| m.ranks_by_photometric() != first.ranks_by_photometric()) {
            return Err(EvalError::Config(
                "all models of a report must have been scored on the same images".into(),
            ));
        }
        Ok(Self { dataset, protocol, ranked_by: first.ranked_by(), models, inference: Default::default() })
    }

    /// The report as pretty JSON (totals and one entry per image, per model).
    pub fn to_json(&self) -> Result<String, EvalError> {
        Ok(serde_json::to_string_pretty(self)?)
    }

    /// The dataset's own table, one row per model, with the mean time per image.
    pub fn table(&self) -> String {
        let m0 = &self.models[0];
        let mut out =
            format!("{}: {} images run, {} with ground truth", self.dataset, m0.images_run, m0.images_scored);
        if m0.scale != 1.0 {
            let _ = write!(out, "; network at {} size, scored at full size", scale_label(m0.scale));
        }
        if m0.quantized_kitti {
            out.push_str("; predictions quantised to KITTI's 1/256 px PNG steps");
        }
        out.push('\n');
        let time = |m: &ModelReport| format!("{:.1}", m.mean_time_ms);
        match self.protocol {
            // Without any truth the benchmark's table would be all dashes.
            _ if m0.images_scored == 0 => {}
            Protocol::Kitti => {
                let header = [
                    "model",
                    "D1-bg noc%",
                    "D1-fg noc%",
                    "D1-all noc%",
                    "D1-bg all%",
                    "D1-fg all%",
                    "D1-all all%",
                    "density%",
                    "EPE px",
                    "ms/img",
                ];
                let rows: Vec<Vec<String>> = self
                    .models
                    .iter()
                    .map(|m| {
                        let (a, n) = (&m.summary.all, m.summary.noc.as_ref());
                        vec![
                            m.model.clone(),
                            num(n.and_then(|n| n.d1_bg_pct), 2),
                            num(n.and_then(|n| n.d1_fg_pct), 2),
                            num(n.and_then(|n| n.d1_all_pct), 2),
                            num(a.d1_bg_pct, 2),
                            num(a.d1_fg_pct, 2),
                            num(a.d1_all_pct, 2),
                            num(a.density_pct, 2),
                            num(a.epe_px, 3),
                            time(m),
                        ]
                    })
                    .collect();
                out.push_str(&render(&header, &rows));
            }
            Protocol::Middlebury | Protocol::Dense => {
                for noc in [true, false] {
                    if !self.models.iter().any(|m| region(&m.summary, noc).is_some()) {
                        continue;
                    }
                    let label = if noc { "non-occluded pixels" } else { "all pixels" };
                    let (header, cells): (&[&str], Cells) = if self.protocol == Protocol::Middlebury {
                        (&MB_HEADER, mb_cells)
                    } else {
                        (&DENSE_HEADER, dense_cells)
                    };
                    let mut header = header.to_vec();
                    header.push("ms/img");
                    let rows: Vec<Vec<String>> = self
                        .models
                        .iter()
                        .map(|m| {
                            let mut row = vec![m.model.clone()];
                            match region(&m.summary, noc) {
                                Some(r) => row.extend(cells(r)),
                                None => row.extend(std::iter::repeat_n("-".to_string(), header.len() - 2)),
                            }
                            row.push(time(m));
                            row
                        })
                        .collect();
                    let _ = writeln!(out, "{label}:");
                    out.push_str(&render(&header, &rows));
                }
            }
        }
        if m0.images_scored < m0.images_run {
            let header = ["model", "photometric", "pixels%", "ms/img"];
            let rows: Vec<Vec<String>> = self
                .models
                .iter()
                .map(|m| {
                    let total: usize = m.images.iter().map(|r| r.width * r.height).sum();
                    let pixels_pct = 100.0 * m.totals_photometric.pixels as f64 / total.max(1) as f64;
                    vec![m.model.clone(), num(m.photometric, 4), format!("{pixels_pct:.2}"), time(m)]
                })
                .collect();
            out.push_str(
                "photometric error of every image (the paper's image term of the right view warped \
                 through the prediction; lower is better; a proxy that needs no truth):\n",
            );
            out.push_str(&render(&header, &rows));
        }
        out
    }
}

/// Folder names for models (file-name safe, unique: `-2`, `-3` … on repeats).
pub fn model_slugs(models: &[String]) -> Vec<String> {
    let mut out: Vec<String> = Vec::with_capacity(models.len());
    for m in models {
        let base = file_stem_for(m);
        let mut slug = base.clone();
        let mut k = 2;
        while out.contains(&slug) {
            slug = format!("{base}-{k}");
            k += 1;
        }
        out.push(slug);
    }
    out
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// The per-image CSV of one model, worst first.
pub(crate) fn per_image_csv(m: &ModelReport) -> String {
    let mut out = String::from(
        "rank,name,width,height,time_ms,d1_all_pct,d1_bg_pct,d1_fg_pct,d1_all_noc_pct,density_pct,epe_px,\
         bad_1_pct,bad_3_pct,mb_bad_0_5_pct,mb_bad_1_pct,mb_bad_2_pct,mb_bad_4_pct,mb_invalid_pct,mb_avgerr_px,\
         photometric\n",
    );
    let opt = |v: Option<f64>| v.map_or_else(String::new, |v| format!("{v}"));
    for (rank, &i) in m.worst_first().iter().enumerate() {
        let r = &m.images[i];
        let a = r.summary.as_ref().map(|s| s.all);
        let n = r.summary.as_ref().and_then(|s| s.noc);
        let f = |g: fn(&RegionSummary) -> Option<f64>| opt(a.as_ref().and_then(g));
        let _ = writeln!(
            out,
            "{},{},{},{},{:.3},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            rank + 1,
            csv_field(&r.name),
            r.width,
            r.height,
            r.time_ms,
            f(|s| s.d1_all_pct),
            f(|s| s.d1_bg_pct),
            f(|s| s.d1_fg_pct),
            opt(n.and_then(|s| s.d1_all_pct)),
            f(|s| s.density_pct),
            f(|s| s.epe_px),
            f(|s| s.bad_1_pct),
            f(|s| s.bad_3_pct),
            f(|s| s.mb_bad_0_5_pct),
            f(|s| s.mb_bad_1_pct),
            f(|s| s.mb_bad_2_pct),
            f(|s| s.mb_bad_4_pct),
            f(|s| s.mb_invalid_pct),
            f(|s| s.mb_avgerr_px),
            opt(r.photometric.mean()),
        );
    }
    out
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

fn md_escape(s: &str) -> String {
    s.replace('|', "\\|").replace('*', "\\*").replace('_', "\\_")
}

/// The worst images of a model that the page shows (at most [`WORST_SHOWN`]), each with the
/// value it is ranked by.
fn shown(m: &ModelReport) -> Vec<(&ImageResult, Option<f64>)> {
    m.worst_first().into_iter().take(WORST_SHOWN).map(|i| (&m.images[i], m.rank_value(i))).collect()
}

fn index_html(report: &EvalReport, slugs: &[String]) -> String {
    let mut h = String::new();
    let title = format!("stereodnn eval: {}", html_escape(&report.dataset));
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{title}</title>\n<style>\n\
         body {{ font-family: sans-serif; margin: 1.5em; }}\n\
         pre {{ background: #f4f4f4; padding: 0.8em; }}\n\
         table.worst td {{ vertical-align: top; padding: 2px; }}\n\
         table.worst img {{ width: 100%; image-rendering: pixelated; }}\n\
         table.worst td.img {{ width: 30%; }}\n\
         </style>\n</head>\n<body>\n<h1>{title}</h1>\n\
         <p>Protocol <b>{}</b>; images ranked by {}. Error maps: KITTI devkit log colours \
         (blue = small, red = D1 outlier), darker where the pixel is occluded, black without truth.</p>\n\
         <pre>{}</pre>\n<p><a href=\"metrics.json\">metrics.json</a></p>\n",
        report.protocol,
        html_escape(report.ranked_by),
        html_escape(&report.table())
    );
    for (m, slug) in report.models.iter().zip(slugs) {
        let _ = write!(
            h,
            "<h2>{}</h2>\n<p><a href=\"{slug}/per_image.csv\">per-image CSV</a> (worst first). \
             The {} worst images:</p>\n<table class=\"worst\">\n\
             <tr><th>#</th><th>image</th><th>left</th><th>disparity</th><th>error</th></tr>\n",
            html_escape(&m.model),
            shown(m).len()
        );
        for (rank, (r, value)) in shown(m).into_iter().enumerate() {
            let value = num(value, 3);
            let err = if r.summary.is_some() {
                format!("<img src=\"{slug}/{}\" alt=\"error\">", ImageWriter::error_file(&r.name))
            } else {
                "no truth".to_string()
            };
            let _ = writeln!(
                h,
                "<tr><td>{}</td><td>{}<br>{value}<br>{:.0} ms</td>\
                 <td class=\"img\"><img src=\"left/{}\" alt=\"left\"></td>\
                 <td class=\"img\"><img src=\"{slug}/{}\" alt=\"disparity\"></td><td class=\"img\">{err}</td></tr>",
                rank + 1,
                html_escape(&r.name),
                r.time_ms,
                ImageWriter::left_file(&r.name),
                ImageWriter::disparity_file(&r.name),
            );
        }
        h.push_str("</table>\n");
    }
    h.push_str("</body>\n</html>\n");
    h
}

fn index_md(report: &EvalReport, slugs: &[String]) -> String {
    let mut s = format!(
        "# stereodnn eval: {}\n\nProtocol **{}**; images ranked by {}. Error maps: KITTI devkit log colours \
         (blue = small, red = D1 outlier), darker where the pixel is occluded, black without truth. \
         All numbers: [metrics.json](metrics.json).\n\n```text\n{}```\n",
        md_escape(&report.dataset),
        report.protocol,
        report.ranked_by,
        report.table()
    );
    for (m, slug) in report.models.iter().zip(slugs) {
        let _ = write!(
            s,
            "\n## {}\n\n[Per-image CSV]({slug}/per_image.csv) (worst first). The {} worst images:\n\n\
             | # | image | {} | left | disparity | error |\n|---|---|---|---|---|---|\n",
            md_escape(&m.model),
            shown(m).len(),
            m.ranked_by()
        );
        for (rank, (r, value)) in shown(m).into_iter().enumerate() {
            let err = if r.summary.is_some() {
                format!("![error]({slug}/{})", ImageWriter::error_file(&r.name))
            } else {
                "no truth".to_string()
            };
            let _ = writeln!(
                s,
                "| {} | {} | {} | ![left](left/{}) | ![disparity]({slug}/{}) | {err} |",
                rank + 1,
                md_escape(&r.name),
                num(value, 3),
                ImageWriter::left_file(&r.name),
                ImageWriter::disparity_file(&r.name)
            );
        }
    }
    s
}

fn write_text(path: &Path, text: &str) -> Result<(), EvalError> {
    Ok(stereodnn_io::atomic::write_atomic(path, text.as_bytes())?)
}

/// Writes into `out`: `metrics.json` (every model, totals and one entry per image),
/// `<slug>/per_image.csv` per model (worst first), `left/<name>_left.png` for the images the page
/// shows (read again from `dataset`), and `index.html` plus `index.md` showing each model's worst
/// [`WORST_SHOWN`] images side by side (left, disparity, error map). The disparity and error
/// images are expected in `out/<slug>/`, written during the run by an [`ImageWriter`];
/// `slugs` come from [`model_slugs`].
pub fn write_report(
    out: &Path,
    report: &EvalReport,
    dataset: &dyn StereoDataset,
    slugs: &[String],
) -> Result<(), EvalError> {
    if slugs.len() != report.models.len() {
        return Err(EvalError::Config(format!(
            "{} model folders for {} models",
            slugs.len(),
            report.models.len()
        )));
    }
    create_dir(out)?;
    write_text(&out.join("metrics.json"), &report.to_json()?)?;
    let left_dir = out.join("left");
    create_dir(&left_dir)?;
    let mut written_left: Vec<usize> = Vec::new();
    for (m, slug) in report.models.iter().zip(slugs) {
        create_dir(&out.join(slug))?;
        write_text(&out.join(slug).join("per_image.csv"), &per_image_csv(m))?;
        for (r, _) in shown(m) {
            if written_left.contains(&r.index) {
                continue;
            }
            let sample = dataset.get(r.index)?;
            let (w, h) = (sample.width(), sample.height());
            let path = left_dir.join(ImageWriter::left_file(&r.name));
            stereodnn_io::write_rgb_png(&path, w, h, &sample.left.to_interleaved_u8())?;
            written_left.push(r.index);
        }
    }
    write_text(&out.join("index.html"), &index_html(report, slugs))?;
    write_text(&out.join("index.md"), &index_md(report, slugs))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::result::PHOTOMETRIC_METRIC;
    use crate::run::{evaluate, EvalOptions};
    use crate::ImageSink;
    use stereodnn_core::{DisparityMap, ImageRgb};
    use stereodnn_data::{InMemoryDataset, StereoSample};

    fn dataset() -> InMemoryDataset {
        InMemoryDataset::new("kitti-like", kitti_like_samples()).unwrap()
    }

    fn kitti_like_samples() -> Vec<StereoSample> {
        (0..12)
            .map(|k| {
                let img = ImageRgb::filled(6, 3, [0.1 * (k % 10) as f32; 3]).unwrap();
                let mut s = StereoSample::from_images(format!("{k:06}_10"), img.clone(), img);
                s.disp_left = Some(DisparityMap::from_dense(6, 3, vec![10.0 + k as f32; 18]).unwrap());
                s.noc_mask = Some(vec![true; 18]);
                s
            })
            .collect()
    }

    /// Predicts 10 px: image k is k px off.
    fn ten(l: &ImageRgb, _: &ImageRgb) -> Result<DisparityMap, String> {
        Ok(DisparityMap::from_dense(l.width(), l.height(), vec![10.0; l.width() * l.height()]).unwrap())
    }

    #[test]
    fn table_csv_and_page() {
        let ds = dataset();
        let dir = tempfile::tempdir().unwrap();
        let names = vec!["m/one.safetensors".to_string(), "m/one.safetensors".to_string()];
        let slugs = model_slugs(&names);
        assert_eq!(slugs, ["m_one.safetensors", "m_one.safetensors-2"]);
        let mut models = Vec::new();
        for (name, slug) in names.iter().zip(&slugs) {
            let mut w = ImageWriter::new(&dir.path().join(slug), 32.0, false).unwrap();
            let mut sinks: [&mut dyn ImageSink; 1] = [&mut w];
            models.push(evaluate(&ds, name, ten, &EvalOptions::new(Protocol::Kitti), &mut sinks).unwrap());
        }
        let report = EvalReport::new(models).unwrap();
        let table = report.table();
        // Images 4..11 are outliers (> 3 px and > 5 %): 8 × 18 of 12 × 18 pixels.
        let d1 = format!("{:.2}", 100.0 * 8.0 / 12.0);
        let rows: Vec<&str> = table.lines().filter(|l| l.starts_with("m/one")).collect();
        assert_eq!(rows.len(), 2, "{table}");
        assert!(rows[0].contains(&d1), "{table}");
        assert!(table.contains("D1-all noc%") && table.contains("quantised"), "{table}");

        write_report(dir.path(), &report, &ds, &slugs).unwrap();
        let csv = std::fs::read_to_string(dir.path().join(&slugs[0]).join("per_image.csv")).unwrap();
        let first: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
        assert_eq!(&first[..2], ["1", "000011_10"]); // 11 px off: the worst
        assert_eq!(first[5], "100");
        assert_eq!(csv.lines().count(), 13);
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.path().join("metrics.json")).unwrap()).unwrap();
        assert_eq!(json["models"][1]["images"].as_array().unwrap().len(), 12);
        // Nothing stated about the inference: no key. Each setting stated appears alone.
        assert!(json.get("inference").is_none(), "{json}");
        let mut stated = report.clone();
        stated.inference.refinement = Some("none".into());
        let j: serde_json::Value = serde_json::from_str(&stated.to_json().unwrap()).unwrap();
        assert_eq!(j["inference"], serde_json::json!({ "refinement": "none" }));
        assert_eq!(json["models"][0]["totals_all"]["kitti"]["outliers_all"], 8 * 18);
        let html = std::fs::read_to_string(dir.path().join("index.html")).unwrap();
        // The ten worst are shown, the two best are not; every referenced file exists.
        assert!(html.contains("000002_10") && !html.contains(">000001_10<"), "{html}");
        for src in html.split("src=\"").skip(1).map(|s| &s[..s.find('"').unwrap()]) {
            assert!(dir.path().join(src).is_file(), "{src} missing");
        }
        let md = std::fs::read_to_string(dir.path().join("index.md")).unwrap();
        assert_eq!(md.matches("![left]").count(), 20);
        assert!(write_report(dir.path(), &report, &ds, &slugs[..1]).is_err());
    }

    #[test]
    fn dense_and_middlebury_tables_have_a_block_per_region() {
        let ds = dataset();
        let r = evaluate(&ds, "net", ten, &EvalOptions::new(Protocol::Dense), &mut []).unwrap();
        let t = EvalReport::new(vec![r.clone()]).unwrap().table();
        assert!(
            t.contains("non-occluded pixels:") && t.contains("all pixels:") && t.contains("EPE px"),
            "{t}"
        );
        let epe = (0..12).sum::<i32>() as f64 / 12.0;
        assert!(t.contains(&format!("{epe:.3}")), "{t}");
        let mut o = EvalOptions::new(Protocol::Middlebury);
        o.limit = Some(3);
        let m = evaluate(&ds, "net", ten, &o, &mut []).unwrap();
        let t = EvalReport::new(vec![m.clone()]).unwrap().table();
        assert!(t.contains("bad-0.5%") && t.contains("avgerr px"), "{t}");
        assert!(EvalReport::new(vec![r, m]).is_err());
        assert!(EvalReport::new(vec![]).is_err());
    }

    #[test]
    fn pairs_without_truth_are_ranked_by_the_photometric_error() {
        // Pair k: the right view is the left shifted by k px; a 2 px prediction fits pair 2 only.
        let (w, h) = (24, 5);
        let texture = |shift: usize| {
            let v: Vec<f32> =
                (0..3 * w * h).map(|i| (((i % w + shift) * 7 + i / w) % 5) as f32 / 4.0).collect();
            ImageRgb::from_planar(w, h, v).unwrap()
        };
        let samples =
            (0..4).map(|k| StereoSample::from_images(format!("pair{k}"), texture(0), texture(k))).collect();
        let ds = InMemoryDataset::new("folder", samples).unwrap();
        let two = |l: &ImageRgb, _: &ImageRgb| -> Result<DisparityMap, String> {
            Ok(DisparityMap::from_dense(l.width(), l.height(), vec![2.0; l.width() * l.height()]).unwrap())
        };
        let m = evaluate(&ds, "net", two, &EvalOptions::new(Protocol::Dense), &mut []).unwrap();
        assert_eq!(m.images_scored, 0);
        assert!(m.ranks_by_photometric());
        let order: Vec<&str> = m.worst_first().iter().map(|&i| m.images[i].name.as_str()).collect();
        assert_eq!(order.last(), Some(&"pair2"), "{order:?}");
        assert!(m.images[2].photometric.mean().unwrap() < 1e-9);
        assert!(m.photometric.unwrap() > 0.0);
        let report = EvalReport::new(vec![m]).unwrap();
        assert_eq!(report.ranked_by, PHOTOMETRIC_METRIC);
        let t = report.table();
        assert!(t.contains("photometric error of every image") && t.contains("pixels%"), "{t}");
        assert!(!t.contains("EPE px"), "{t}");
        // Scored datasets keep their table as it was.
        let scored = evaluate(&dataset(), "net", ten, &EvalOptions::new(Protocol::Dense), &mut []).unwrap();
        assert!(!EvalReport::new(vec![scored.clone()]).unwrap().table().contains("photometric"));
        // Where only some images have truth, both tables show, and those without rank last.
        let mut mixed = kitti_like_samples();
        mixed[3].disp_left = None;
        mixed[3].noc_mask = None;
        let mixed = InMemoryDataset::new("kitti-like", mixed).unwrap();
        let m = evaluate(&mixed, "net", ten, &EvalOptions::new(Protocol::Dense), &mut []).unwrap();
        assert_eq!((m.images_run, m.images_scored, m.ranks_by_photometric()), (12, 11, false));
        assert_eq!(m.worst_first().last().map(|&i| m.images[i].name.as_str()), Some("000003_10"));
        let t = EvalReport::new(vec![m]).unwrap().table();
        assert!(t.contains("EPE px") && t.contains("photometric error of every image"), "{t}");
        // A page cannot rank one model by truth and another by the photometric error.
        let unscored = evaluate(&ds, "net", two, &EvalOptions::new(Protocol::Dense), &mut []).unwrap();
        let mut renamed = scored;
        renamed.dataset = "folder".into();
        assert!(EvalReport::new(vec![unscored, renamed]).is_err());
    }

    #[test]
    fn escaping() {
        assert_eq!(csv_field("a,b\"c"), "\"a,b\"\"c\"");
        assert_eq!(html_escape("<a&b>"), "&lt;a&amp;b&gt;");
        assert_eq!(render(&["x", "yy"], &[vec!["long".into(), "1".into()]]), "x     yy\nlong   1\n");
        assert_eq!(scale_label(1.0 / 3.0), "1/3");
        assert_eq!(scale_label(0.75), "0.75×");
        assert_eq!(scale_label(1.5), "1.5×");
    }
}
