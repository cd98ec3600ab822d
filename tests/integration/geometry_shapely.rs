//! Checks the overlap measures of `geometry` against Shapely (GEOS) on the
//! random box pairs written by `tools/geometry/generate.py`.

use autoselect::pipeline::geometry::{giou_3d, iou_3d, iou_bev, Box3d};

fn boxed(v: &[f64]) -> Box3d {
    Box3d {
        x: v[0],
        y: v[1],
        z: v[2],
        l: v[3],
        w: v[4],
        h: v[5],
        ry: v[6],
    }
}

#[test]
fn overlaps_match_shapely() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/iou_shapely.txt");
    let text = std::fs::read_to_string(path).expect("read shapely fixture");
    let mut count = 0;
    for (n, line) in text.lines().filter(|l| !l.starts_with('#')).enumerate() {
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|s| s.parse().expect("number"))
            .collect();
        assert_eq!(v.len(), 17, "line {n}");
        let (a, b) = (boxed(&v[0..7]), boxed(&v[7..14]));
        let checks = [
            ("iou_3d", iou_3d(&a, &b), v[14]),
            ("iou_bev", iou_bev(&a, &b), v[15]),
            ("giou_3d", giou_3d(&a, &b), v[16]),
            ("giou_3d swapped", giou_3d(&b, &a), v[16]),
        ];
        for (what, got, want) in checks {
            assert!(
                (got - want).abs() < 1e-9,
                "pair {n} {what}: {got} vs Shapely {want}"
            );
        }
        count += 1;
    }
    assert_eq!(count, 400);
}
