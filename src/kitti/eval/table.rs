//! The evaluation's outputs for people and programs: the Markdown table,
//! the headline numbers as keyed values (`autoselect eval --json`, the
//! Python package's `evaluate`) and the confidence sweep as CSV
//! (`eval --curve-csv`, read back by `autoselect plot sweep`).

use super::{Criterion, EvalReport};

/// A Markdown table in the layout of the AutoSelect paper's Table 1: one row
/// a report, `label` first; sAMOTA, AMOTA, AMOTP, MOTA, MOTP in percent, then
/// the IDS, FRAG, FP and FN counts (CLEAR metrics at the best threshold).
pub fn format_table(rows: &[(String, &EvalReport)]) -> String {
    let mut s = String::new();
    s.push_str("| Method | sAMOTA (%) | AMOTA (%) | AMOTP (%) | MOTA (%) | MOTP (%) | IDS | FRAG | FP | FN |\n");
    s.push_str("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for (label, r) in rows {
        s.push_str(&format!(
            "| {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {} | {} | {} | {} |\n",
            label,
            100.0 * r.samota,
            100.0 * r.amota,
            100.0 * r.amotp,
            100.0 * r.best.mota,
            100.0 * r.best.motp,
            r.best.ids,
            r.best.frag,
            r.best.fp,
            r.best.fn_,
        ));
    }
    s
}

/// A Markdown table of the MOTA a deployed tracker gets without the
/// evaluation's oracle (the best threshold found on the evaluated data):
/// with no score threshold and, when given, at a threshold fixed beforehand.
pub fn format_threshold_free_table(rows: &[(String, &EvalReport)]) -> String {
    let fixed = rows.iter().find_map(|(_, r)| r.at_fixed_threshold.as_ref());
    let mut s = String::from("| Method | MOTA, no threshold (%) | FP | FN | IDS |");
    if let Some((t, _)) = fixed {
        s += &format!(" MOTA at score >= {t} (%) | FP | FN | IDS |");
    }
    s += "\n|---|---:|---:|---:|---:|";
    if fixed.is_some() {
        s += "---:|---:|---:|---:|";
    }
    s += "\n";
    for (label, r) in rows {
        let a = &r.all_tracks;
        s += &format!(
            "| {label} | {:.2} | {} | {} | {} |",
            100.0 * a.mota,
            a.fp,
            a.fn_,
            a.ids
        );
        if let Some((_, m)) = &r.at_fixed_threshold {
            s += &format!(
                " {:.2} | {} | {} | {} |",
                100.0 * m.mota,
                m.fp,
                m.fn_,
                m.ids
            );
        }
        s += "\n";
    }
    s
}

/// One value of an [`EvalReport::summary`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SummaryValue {
    Fraction(f64),
    Count(u64),
    Name(&'static str),
}

impl EvalReport {
    /// The report's headline numbers as `(key, value)` pairs, in the order
    /// and with the keys of `autoselect eval --json`: `sAMOTA AMOTA AMOTP
    /// MOTA MOTP MODA IDS FRAG FP FN TP recall precision best_threshold MT
    /// PT ML criterion iou`, then MOTA/FP/FN/IDS of all tracks
    /// (`*_no_threshold`) and, with a fixed score threshold, `score_threshold`
    /// and MOTA/FP/FN/IDS at it (`*_at_threshold`) (fractions, not percent;
    /// `MT PT ML` of the scored trajectories).
    pub fn summary(&self) -> Vec<(&'static str, SummaryValue)> {
        use SummaryValue::{Count, Fraction, Name};
        let m = &self.best;
        let mut values = vec![
            ("sAMOTA", Fraction(self.samota)),
            ("AMOTA", Fraction(self.amota)),
            ("AMOTP", Fraction(self.amotp)),
            ("MOTA", Fraction(m.mota)),
            ("MOTP", Fraction(m.motp)),
            ("MODA", Fraction(m.moda)),
            ("IDS", Count(m.ids as u64)),
            ("FRAG", Count(m.frag as u64)),
            ("FP", Count(m.fp as u64)),
            ("FN", Count(m.fn_ as u64)),
            ("TP", Count(m.tp as u64)),
            ("recall", Fraction(m.recall)),
            ("precision", Fraction(m.precision)),
            ("best_threshold", Fraction(self.best_threshold)),
            ("MT", Fraction(m.mt)),
            ("PT", Fraction(m.pt)),
            ("ML", Fraction(m.ml)),
            (
                "criterion",
                Name(match self.criterion {
                    Criterion::Iou3d => "3d",
                    Criterion::Iou2d => "2d",
                }),
            ),
            ("iou", Fraction(self.min_overlap)),
            ("MOTA_no_threshold", Fraction(self.all_tracks.mota)),
            ("FP_no_threshold", Count(self.all_tracks.fp as u64)),
            ("FN_no_threshold", Count(self.all_tracks.fn_ as u64)),
            ("IDS_no_threshold", Count(self.all_tracks.ids as u64)),
        ];
        if let Some((threshold, m)) = &self.at_fixed_threshold {
            values.extend([
                ("score_threshold", Fraction(*threshold)),
                ("MOTA_at_threshold", Fraction(m.mota)),
                ("FP_at_threshold", Count(m.fp as u64)),
                ("FN_at_threshold", Count(m.fn_ as u64)),
                ("IDS_at_threshold", Count(m.ids as u64)),
            ]);
        }
        values
    }
}

/// The columns of [`format_sweep_csv`].
pub const SWEEP_CSV_HEADER: &str = "class,iou,threshold,recall,sMOTA,MOTA,MOTP,FP,FN,IDS";

/// Every report's confidence sweep as CSV, header first, one row a sampled
/// threshold: the class in lower case, the overlap threshold and the
/// floating-point values in Rust's shortest round-trip form.
pub fn format_sweep_csv(reports: &[&EvalReport]) -> String {
    let mut text = format!("{SWEEP_CSV_HEADER}\n");
    for r in reports {
        let class = r.class.kitti_name().to_ascii_lowercase();
        for p in &r.sweep {
            let m = &p.metrics;
            text += &format!(
                "{class},{},{},{},{},{},{},{},{},{}\n",
                r.min_overlap,
                p.threshold,
                p.recall_level,
                p.smota,
                m.mota,
                m.motp,
                m.fp,
                m.fn_,
                m.ids
            );
        }
    }
    text
}
