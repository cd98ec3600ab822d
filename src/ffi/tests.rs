//! Unit tests of the panic guard, the last error and the config overrides.

use std::ffi::CStr;

use super::convert::apply_config;
use super::*;
use crate::config::{Config, ReportScore, SelectionGates};

fn last_error() -> String {
    // SAFETY: the pointer is the thread-local message, valid until the
    // next call on this thread.
    unsafe { CStr::from_ptr(autoselect_last_error()) }
        .to_string_lossy()
        .into_owned()
}

#[test]
fn a_panic_becomes_a_status_and_a_message() {
    let status = guard("entry", || panic!("boom {}", 42));
    assert_eq!(status, AUTOSELECT_PANIC);
    assert_eq!(last_error(), "entry: internal panic: boom 42");
    assert_eq!(guard("entry", || Ok(())), AUTOSELECT_OK);
    assert_eq!(last_error(), "");
}

#[test]
fn last_error_is_per_thread() {
    let status = guard("here", || Err(fail(AUTOSELECT_INVALID_ARGUMENT, "bad")));
    assert_eq!(status, AUTOSELECT_INVALID_ARGUMENT);
    let other = std::thread::spawn(last_error).join().unwrap();
    assert_eq!(other, "");
    assert_eq!(last_error(), "here: bad");
}

#[test]
fn config_overrides_and_their_checks() {
    let mut c = std::mem::MaybeUninit::<autoselect_config>::uninit();
    assert_eq!(
        // SAFETY: `c` is writable memory for one config.
        unsafe { autoselect_config_init(c.as_mut_ptr()) },
        AUTOSELECT_OK
    );
    // SAFETY: initialised by the call above.
    let c = unsafe { c.assume_init() };
    let base = Config::default();
    assert_eq!(apply_config(base.clone(), &c).ok(), Some(base.clone()));
    let set = autoselect_config {
        history: 3,
        lambda_threshold: 0.25,
        score_threshold: f32::NEG_INFINITY,
        edge_gate_m: f32::INFINITY,
        affinity_threshold: 0.7,
        min_hits: 1,
        max_age: 4,
        ..c
    };
    let got = apply_config(
        Config {
            score_threshold: Some(2.0),
            edge_gate_m: Some(5.0),
            ..base.clone()
        },
        &set,
    )
    .ok()
    .unwrap();
    assert_eq!(
        got,
        Config {
            history: 3,
            lambda_threshold: 0.25,
            score_threshold: None,
            edge_gate_m: None,
            affinity_threshold: 0.7,
            min_hits: 1,
            max_age: 4,
            ..base.clone()
        }
    );
    let gate = autoselect_config {
        edge_gate_m: 2.5,
        score_threshold: 1.0,
        ..c
    };
    let got = apply_config(base.clone(), &gate).ok().unwrap();
    assert_eq!(
        (got.edge_gate_m, got.score_threshold),
        (Some(2.5), Some(1.0))
    );
    let bad = autoselect_config {
        affinity_threshold: f32::INFINITY,
        ..c
    };
    assert!(apply_config(base.clone(), &bad).is_err());
    let v2 = autoselect_config {
        selection_gates: 1,
        report_score: 1,
        ..c
    };
    let got = apply_config(base.clone(), &v2).ok().unwrap();
    assert_eq!(
        (got.selection_gates, got.report_score),
        (SelectionGates::Births, ReportScore::Lambda)
    );
    for bad in [
        autoselect_config {
            selection_gates: 2,
            ..c
        },
        autoselect_config {
            report_score: 2,
            ..c
        },
    ] {
        assert!(apply_config(base.clone(), &bad).is_err());
    }
}

#[test]
fn status_names_match_the_enum() {
    for (status, name) in [
        (AUTOSELECT_OK, "AUTOSELECT_OK"),
        (AUTOSELECT_INVALID_HANDLE, "AUTOSELECT_INVALID_HANDLE"),
        (AUTOSELECT_PANIC, "AUTOSELECT_PANIC"),
    ] {
        // SAFETY: status names are static NUL-terminated strings.
        let got = unsafe { CStr::from_ptr(autoselect_status_name(status as i32)) };
        assert_eq!(got.to_str().unwrap(), name);
    }
}
