//! The project's own file formats: golden case files with their
//! verification, and run records for bit-exact replay.

pub mod case;
pub mod record;
pub mod sha256;
