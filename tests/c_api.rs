//! The C API from C: compiles `examples/c/track.c` and `examples/c/errors.c`
//! with the system C compiler (`cc`) against the cdylib cargo built for this
//! test run, runs them and checks their exit status and output.

use std::path::{Path, PathBuf};
use std::process::Command;

/// The directory holding this test's `libautoselect.so` (cargo builds the
/// library's cdylib next to the test executables).
fn lib_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe.parent().expect("deps directory").to_path_buf();
    assert!(
        dir.join("libautoselect.so").exists() || dir.join("libautoselect.dylib").exists(),
        "no cdylib in {}",
        dir.display()
    );
    dir
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The shipped Car model (frame-level selection, motion branches).
fn weights() -> PathBuf {
    root().join("weights/car_frame.safetensors")
}

/// Compiles one example and runs it with the weights; returns (status, stdout).
fn build_and_run(name: &str) -> (i32, String) {
    let lib = lib_dir();
    let out_dir = tempfile::tempdir().unwrap();
    let exe = out_dir.path().join(name);
    let status = Command::new("cc")
        .args(["-std=c11", "-Wall", "-Wextra", "-Werror"])
        .arg(root().join(format!("examples/c/{name}.c")))
        .arg(format!("-I{}", root().join("include").display()))
        .arg(format!("-L{}", lib.display()))
        .args(["-lautoselect", "-lm"])
        .arg(format!("-Wl,-rpath,{}", lib.display()))
        .arg("-o")
        .arg(&exe)
        .status()
        .expect("run cc");
    assert!(status.success(), "cc failed on {name}.c");
    // cargo's LD_LIBRARY_PATH may name target/debug, whose uplifted
    // library can be older than this run's; the rpath names the right one.
    let output = Command::new(&exe)
        .arg(weights())
        .env_remove("LD_LIBRARY_PATH")
        .output()
        .expect("run example");
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.is_empty() || output.status.success(),
        "{name}: {stderr}"
    );
    (output.status.code().unwrap_or(-1), stdout)
}

/// Track ids listed on the `frame NN:` line of track.c's output.
fn ids_of_frame(stdout: &str, frame: usize) -> Vec<u64> {
    let prefix = format!("frame {frame:2}:");
    let line = stdout
        .lines()
        .find(|l| l.starts_with(&prefix))
        .unwrap_or_else(|| panic!("no line for frame {frame}:\n{stdout}"));
    let tracks = line.rsplit("tracks:").next().unwrap();
    tracks
        .split_whitespace()
        .map(|t| t.split('@').next().unwrap().parse().unwrap())
        .collect()
}

#[test]
fn track_example_follows_three_cars() {
    let (status, stdout) = build_and_run("track");
    assert_eq!(status, 0, "{stdout}");
    assert!(stdout.starts_with(&format!("autoselect {}", env!("CARGO_PKG_VERSION"))));
    assert_eq!(
        stdout.lines().filter(|l| l.starts_with("frame ")).count(),
        20
    );
    assert!(stdout.contains("done: 20 frames"), "{stdout}");
    // Every frame has three or four detections (the false positive in
    // frames 0, 5, 10, 15).
    for f in 0..20 {
        let want = if f % 5 == 0 { 4 } else { 3 };
        assert!(
            stdout.contains(&format!("frame {f:2}: {want} detections")),
            "frame {f}:\n{stdout}"
        );
    }
    // Frame 0: the -0.8 false positive is dropped by the selection, the
    // three cars (scores 7 to 9.5) are kept and, in the warm-up frames,
    // reported with ids 1, 2, 3.
    assert!(
        stdout.contains("frame  0: 4 detections, 3 kept, 0 tracklets"),
        "{stdout}"
    );
    assert_eq!(ids_of_frame(&stdout, 0), vec![1, 2, 3], "{stdout}");
    // Later frames associate against the live tracklets.
    assert!(
        stdout.contains("frame  1: 3 detections, 3 kept, 3 tracklets"),
        "{stdout}"
    );
}

#[test]
fn errors_example_checks_every_error_path() {
    let (status, stdout) = build_and_run("errors");
    assert_eq!(status, 0, "{stdout}");
    assert!(!stdout.contains("FAIL"), "{stdout}");
    let summary = stdout.lines().last().unwrap();
    assert!(summary.ends_with("checks, 0 failed"), "{summary}");
    let checks: usize = summary
        .strip_prefix("errors: ")
        .and_then(|s| s.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap();
    assert!(checks >= 50, "{summary}");
    // Each failure status appears with its message.
    for status in [
        "AUTOSELECT_NULL_ARGUMENT: autoselect_config_init: config is NULL",
        "AUTOSELECT_IO_ERROR: autoselect_tracker_new_from_file: /nonexistent/w.safetensors",
        "AUTOSELECT_INVALID_WEIGHTS: autoselect_tracker_new_from_memory: <memory>",
        "AUTOSELECT_INVALID_ARGUMENT: autoselect_tracker_step: input `detections[0].box3d`",
        "AUTOSELECT_INVALID_HANDLE: autoselect_tracker_free: not a live tracker handle",
        "AUTOSELECT_BUFFER_TOO_SMALL: autoselect_tracker_get_output: output.",
        "AUTOSELECT_NO_OUTPUT: autoselect_tracker_output_sizes: no frame has been stepped",
    ] {
        assert!(stdout.contains(status), "missing `{status}`:\n{stdout}");
    }
}
