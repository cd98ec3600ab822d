//! Checks `matching::linear_sum_assignment` against SciPy's answers, tie
//! choices included, on the fixture written by `tools/lsap/generate.py`.

use autoselect::engine::matching::{linear_sum_assignment, linear_sum_assignment_f32};

struct Case {
    name: String,
    nrows: usize,
    ncols: usize,
    maximize: bool,
    cost: Vec<f64>,
    expected: Vec<(usize, usize)>,
}

fn field<'a>(line: Option<&'a str>, tag: &str) -> Vec<&'a str> {
    let line = line.unwrap_or_else(|| panic!("fixture ends before a '{tag}' line"));
    let mut parts = line.split_whitespace();
    assert_eq!(parts.next(), Some(tag), "expected a '{tag}' line: {line}");
    parts.collect()
}

fn load() -> Vec<Case> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/lsap_scipy.txt");
    let text = std::fs::read_to_string(path).expect("read lsap fixture");
    let mut lines = text.lines().filter(|l| !l.starts_with('#'));
    let mut cases = Vec::new();
    while let Some(head) = lines.next() {
        let h = field(Some(head), "case");
        let cost = field(lines.next(), "cost");
        let rows = field(lines.next(), "rows");
        let cols = field(lines.next(), "cols");
        let num = |s: &str| s.parse::<usize>().expect("index");
        cases.push(Case {
            name: h[0].to_string(),
            nrows: num(h[1]),
            ncols: num(h[2]),
            maximize: h[3] == "1",
            cost: cost.iter().map(|s| s.parse().expect("cost")).collect(),
            expected: rows
                .iter()
                .zip(cols.iter())
                .map(|(r, c)| (num(r), num(c)))
                .collect(),
        });
    }
    cases
}

#[test]
fn matches_scipy_on_every_fixture_case() {
    let cases = load();
    assert!(cases.len() >= 500, "fixture has only {} cases", cases.len());
    let mut failures = Vec::new();
    for case in &cases {
        assert_eq!(case.cost.len(), case.nrows * case.ncols, "{}", case.name);
        let got = linear_sum_assignment(&case.cost, case.nrows, case.ncols, case.maximize)
            .unwrap_or_else(|e| panic!("{}: {e}", case.name));
        if got != case.expected {
            failures.push(format!(
                "{}: got {got:?}, SciPy {:?}",
                case.name, case.expected
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} differ:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
}

#[test]
fn f32_entry_point_matches_scipy_on_float32_cases() {
    let mut checked = 0;
    for case in load().iter().filter(|c| c.name.starts_with("aff")) {
        // The fixture holds float32 values written exactly as float64.
        let narrow: Vec<f32> = case.cost.iter().map(|&v| v as f32).collect();
        assert!(narrow
            .iter()
            .zip(&case.cost)
            .all(|(&n, &w)| f64::from(n) == w));
        let got =
            linear_sum_assignment_f32(&narrow, case.nrows, case.ncols, case.maximize).unwrap();
        assert_eq!(got, case.expected, "{}", case.name);
        checked += 1;
    }
    assert!(checked >= 100);
}
