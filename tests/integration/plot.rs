//! `eval --curve-csv` and `autoselect plot` on KITTI sequence 0000: the
//! sweep CSV against the protocol's own sums (sAMOTA and AMOTA are the sums
//! of sMOTA and MOTA over the sampled thresholds divided by 40), each of
//! the three figures written as PNG (signature and size in the header) and
//! SVG, and malformed inputs refused naming file and line. Fails when the
//! data is missing under CI=true, skips otherwise.
#![cfg(feature = "cli")]

use crate::common::{kitti_root, Scratch};
use std::path::Path;
use std::process::{Command, Output};

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_autoselect"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(args)
        .output()
        .unwrap()
}

fn ok(o: &Output) {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A 1000 x 600 PNG: the signature, then the IHDR chunk's width and height.
fn assert_png(path: &Path) {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}", path.display());
    assert_eq!(&bytes[12..16], b"IHDR");
    let width = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    let height = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
    assert_eq!((width, height), (1000, 600));
}

/// An SVG document of the figure's size holding the text `label`.
fn assert_svg(path: &Path, label: &str) {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(text.starts_with("<svg"), "{}", path.display());
    assert!(text.contains(r#"width="1000""#) && text.contains(r#"height="600""#));
    assert!(text.contains(label), "no {label:?} in {}", path.display());
    assert!(text.trim_end().ends_with("</svg>"));
}

#[test]
fn curve_csv_sums_to_the_report_and_every_figure_is_drawn() {
    let Some(data) = kitti_root() else { return };
    let scratch = Scratch::new();
    let seqmap = scratch.join("one.seqmap");
    std::fs::write(&seqmap, "0000 empty 000000 000154\n").unwrap();
    // The dump's directory does not exist yet: track makes it.
    let (res, dump) = (scratch.join("res"), scratch.join("new/selection.csv"));
    let mut track = crate::common::track_args(&data, &seqmap, "Car", &res);
    track.extend([
        "--tracker",
        "autoselect",
        "--weights",
        "weights/car_frame.safetensors",
    ]);
    track.extend(["--dump-selection", s(&dump)]);
    ok(&run(&track));
    let (json, curve) = (scratch.join("m.json"), scratch.join("curve.csv"));
    ok(&run(&[
        "eval",
        "--labels",
        s(&data.join("labels")),
        "--seqmap",
        s(&seqmap),
        "--class",
        "car",
        "--iou",
        "0.25,0.5",
        "--json",
        s(&json),
        "--curve-csv",
        s(&curve),
        s(&res),
    ]));

    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let text = std::fs::read_to_string(&curve).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("class,iou,threshold,recall,sMOTA,MOTA,MOTP,FP,FN,IDS")
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    for iou in ["0.25", "0.5"] {
        let sweep: Vec<&Vec<&str>> = rows.iter().filter(|r| r[1] == iou).collect();
        assert!(
            !sweep.is_empty() && sweep.len() <= 40,
            "{iou}: {}",
            sweep.len()
        );
        assert!(sweep.iter().all(|r| r.len() == 10 && r[0] == "car"));
        let sum = |column: usize| -> f64 {
            sweep
                .iter()
                .map(|r| r[column].parse::<f64>().unwrap())
                .sum()
        };
        let expected = &report["car"][iou];
        let close = |a: f64, b: f64| (a - b).abs() < 1e-9;
        assert!(
            close(sum(4) / 40.0, expected["sAMOTA"].as_f64().unwrap()),
            "{iou}"
        );
        assert!(
            close(sum(5) / 40.0, expected["AMOTA"].as_f64().unwrap()),
            "{iou}"
        );
        // Recall levels 1/40, 2/40, ... in order.
        for (k, r) in sweep.iter().enumerate() {
            assert!(
                close(r[3].parse().unwrap(), (k + 1) as f64 / 40.0),
                "{iou}: {r:?}"
            );
        }
    }

    let (results, labels) = (res.join("0000.txt"), data.join("labels/0000.txt"));
    let figures: [(&str, Vec<&str>, &str); 3] = [
        ("selection", vec![s(&dump)], "tau"),
        ("bev", vec![s(&results), "--labels", s(&labels)], "bird"),
        ("sweep", vec![s(&curve)], "sMOTA"),
    ];
    for (figure, inputs, label) in &figures {
        for ext in ["png", "svg"] {
            let out = scratch.join(&format!("{figure}.{ext}"));
            let mut args = vec!["plot", figure];
            args.extend(inputs.iter().copied());
            args.extend(["--out", s(&out)]);
            ok(&run(&args));
            match ext {
                "png" => assert_png(&out),
                _ => assert_svg(&out, label),
            }
        }
    }

    let bad = scratch.join("bad.csv");
    std::fs::write(
        &bad,
        "class,iou,threshold,recall,sMOTA,MOTA,MOTP,FP,FN,IDS\ncar,0.25,0.5\n",
    )
    .unwrap();
    let o = run(&["plot", "sweep", s(&bad), "--out", s(&scratch.join("x.png"))]);
    assert_eq!(o.status.code(), Some(2));
    let message = String::from_utf8_lossy(&o.stderr);
    assert!(message.contains("bad.csv:2"), "{message}");
    let o = run(&[
        "plot",
        "sweep",
        s(&curve),
        "--out",
        s(&scratch.join("x.jpg")),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains(".png or .svg"));
}
