//! The layers of the source tree (README, "Architecture") import only the
//! layers below them: every `crate::<module>` path in a layer's files must
//! name a module of a lower layer (or its own).

use std::path::{Path, PathBuf};

/// Bottom to top; each entry is a layer's files and the crate modules it
/// may not name.
const LAYERS: &[(&str, &[&str])] = &[
    (
        "error.rs",
        &[
            "engine", "pipeline", "tracker", "io", "session", "ffi", "kitti", "sensor",
        ],
    ),
    (
        "config.rs",
        &[
            "engine", "pipeline", "tracker", "io", "session", "ffi", "kitti", "sensor",
        ],
    ),
    (
        "sensor.rs",
        &[
            "engine", "pipeline", "tracker", "io", "session", "ffi", "kitti",
        ],
    ),
    (
        "engine",
        &[
            "pipeline", "tracker", "io", "session", "ffi", "kitti", "sensor",
        ],
    ),
    ("pipeline", &["tracker", "io", "session", "ffi", "kitti"]),
    ("tracker", &["io", "session", "ffi", "kitti"]),
    ("io", &["session", "ffi", "kitti"]),
    ("session.rs", &["ffi", "kitti"]),
    ("ffi", &["kitti"]),
];

fn rust_files(path: &Path, out: &mut Vec<PathBuf>) {
    if path.is_dir() {
        for entry in std::fs::read_dir(path).unwrap() {
            rust_files(&entry.unwrap().path(), out);
        }
    } else if path.extension().is_some_and(|e| e == "rs") {
        out.push(path.to_path_buf());
    }
}

#[test]
fn no_layer_imports_one_above_it() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut violations = Vec::new();
    for (layer, forbidden) in LAYERS {
        let mut files = Vec::new();
        rust_files(&src.join(layer), &mut files);
        assert!(!files.is_empty(), "layer {layer} has no files");
        for file in files {
            let text = std::fs::read_to_string(&file).unwrap();
            for (n, line) in text.lines().enumerate() {
                for module in *forbidden {
                    let path = format!("crate::{module}");
                    let hit = line.match_indices(&path).any(|(at, _)| {
                        !line[at + path.len()..]
                            .starts_with(|c: char| c.is_alphanumeric() || c == '_')
                    });
                    if hit {
                        violations.push(format!("{}:{}: {}", file.display(), n + 1, line.trim()));
                    }
                }
                // The crate root re-exports from every layer, so a layer
                // naming `crate::Name` may reach above itself.
                let through_root = line
                    .match_indices("crate::")
                    .any(|(at, _)| line[at + 7..].starts_with(|c: char| c.is_ascii_uppercase()));
                if through_root {
                    violations.push(format!("{}:{}: {}", file.display(), n + 1, line.trim()));
                }
            }
        }
    }
    assert!(
        violations.is_empty(),
        "imports back up:\n{}",
        violations.join("\n")
    );
}
