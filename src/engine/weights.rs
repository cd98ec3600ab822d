//! Safetensors files (weights and golden cases): read into memory (or
//! memory mapped on explicit, unsafe opt-in), header validated, tensors
//! handed out by name with their dtype checked.
//!
//! F32 tensors are used in place when their bytes are 4-byte aligned (the
//! format does not promise alignment) and copied once when not. F16 and BF16
//! tensors are widened to f32 once, at load time.

use std::collections::BTreeMap;
use std::ops::{Deref, Range};
use std::path::Path;
use std::sync::Arc;

use safetensors::{Dtype, SafeTensors};

use crate::error::{Error, Result};
use crate::limits;

/// The bytes behind a file: a read-only memory map or an owned buffer.
enum Storage {
    Mapped(memmap2::Mmap),
    Owned(Vec<u8>),
}

impl Storage {
    fn bytes(&self) -> &[u8] {
        match self {
            Storage::Mapped(map) => map,
            Storage::Owned(bytes) => bytes,
        }
    }
}

struct Entry {
    dtype: Dtype,
    shape: Vec<usize>,
    bytes: Range<usize>,
}

/// A parsed safetensors file. Cheap to keep around: tensors borrow from the
/// shared storage.
pub struct TensorFile {
    origin: String,
    storage: Arc<Storage>,
    entries: BTreeMap<String, Entry>,
    metadata: BTreeMap<String, String>,
}

impl TensorFile {
    /// Reads a whole file into memory and validates it.
    ///
    /// The bytes are copied, not mapped: the file may be truncated or
    /// rewritten on disk (a user re-exporting weights to the same path)
    /// while the returned value lives, and the process is unaffected.
    pub fn open(path: &Path) -> Result<Self> {
        Self::parse(
            Storage::Owned(read_bounded(path)?),
            path.display().to_string(),
        )
    }

    /// Memory maps a file instead of copying it (opt-in, for large files
    /// shared between processes).
    ///
    /// # Safety
    /// The file must not be truncated or modified, by this or any other
    /// process, while the returned value or any tensor taken from it lives:
    /// reading a page that a truncation removed raises SIGBUS, and a rewrite
    /// changes values that were validated at load time.
    pub unsafe fn open_mapped(path: &Path) -> Result<Self> {
        let (file, len) = open_regular(path)?;
        // Zero-length maps are an error on some platforms; an empty file is
        // simply an invalid header, reported by the parser.
        let storage = if len == 0 {
            Storage::Owned(Vec::new())
        } else {
            // SAFETY: read-only map tied to the storage's lifetime; the
            // caller guarantees the file does not change under it.
            Storage::Mapped(
                unsafe { memmap2::Mmap::map(&file) }.map_err(|source| Error::Io {
                    path: path.to_path_buf(),
                    source,
                })?,
            )
        };
        Self::parse(storage, path.display().to_string())
    }

    /// Validates an in-memory file; `origin` names it in errors.
    pub fn from_bytes(bytes: Vec<u8>, origin: impl Into<String>) -> Result<Self> {
        Self::parse(Storage::Owned(bytes), origin.into())
    }

    fn parse(storage: Storage, origin: String) -> Result<Self> {
        let buffer = storage.bytes();
        let parsed = SafeTensors::deserialize(buffer).map_err(|e| Error::Format {
            origin: origin.clone(),
            problem: match (&e, inconsistent_tensor(buffer)) {
                (safetensors::SafeTensorError::TensorInvalidInfo, Some(name)) => {
                    format!("tensor `{name}`: its shape and dtype do not match its data offsets")
                }
                _ => e.to_string(),
            },
        })?;
        let (_, header) = SafeTensors::read_metadata(buffer).map_err(|e| Error::Format {
            origin: origin.clone(),
            problem: e.to_string(),
        })?;
        let metadata = header
            .metadata()
            .as_ref()
            .map(|m| m.iter().map(|(k, v)| (k.clone(), v.clone())).collect())
            .unwrap_or_default();
        let base = buffer.as_ptr() as usize;
        let entries = parsed
            .iter()
            .map(|(name, view)| {
                let start = view.data().as_ptr() as usize - base;
                let entry = Entry {
                    dtype: view.dtype(),
                    shape: view.shape().to_vec(),
                    bytes: start..start + view.data().len(),
                };
                (name.to_string(), entry)
            })
            .collect();
        Ok(TensorFile {
            origin,
            storage: Arc::new(storage),
            entries,
            metadata,
        })
    }

    /// The path (or given name) of the file, for error messages.
    pub fn origin(&self) -> &str {
        &self.origin
    }

    /// Tensor names in sorted order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.entries.keys().map(String::as_str)
    }

    pub fn contains(&self, name: &str) -> bool {
        self.entries.contains_key(name)
    }

    /// The `__metadata__` map (empty when absent).
    pub fn metadata(&self) -> &BTreeMap<String, String> {
        &self.metadata
    }

    /// The shape of a tensor, or a missing-tensor error.
    pub fn shape(&self, name: &str) -> Result<&[usize]> {
        Ok(&self.entry(name)?.shape)
    }

    /// The dtype name of a tensor as the format spells it (`F32`, `I64`, ...).
    pub fn dtype_name(&self, name: &str) -> Result<String> {
        Ok(format!("{:?}", self.entry(name)?.dtype))
    }

    fn entry(&self, name: &str) -> Result<&Entry> {
        self.entries.get(name).ok_or_else(|| Error::MissingTensor {
            origin: self.origin.clone(),
            tensor: name.to_string(),
        })
    }

    fn dtype_error(&self, name: &str, dtype: Dtype, expected: &'static str) -> Error {
        Error::Dtype {
            origin: self.origin.clone(),
            tensor: name.to_string(),
            dtype: format!("{dtype:?}"),
            expected,
        }
    }

    /// A floating-point tensor as f32 (F32 in place or copied; F16/BF16
    /// widened). Values are not checked: case inputs may hold junk padding.
    pub fn f32(&self, name: &str) -> Result<F32Tensor> {
        let entry = self.entry(name)?;
        let raw = &self.storage.bytes()[entry.bytes.clone()];
        let data = match entry.dtype {
            Dtype::F32 => {
                let aligned = (raw.as_ptr() as usize) % std::mem::align_of::<f32>() == 0;
                if aligned && cfg!(target_endian = "little") {
                    F32Data::Mapped {
                        storage: Arc::clone(&self.storage),
                        bytes: entry.bytes.clone(),
                    }
                } else {
                    F32Data::Owned(
                        raw.chunks_exact(4)
                            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                            .collect(),
                    )
                }
            }
            Dtype::F16 => F32Data::Owned(
                raw.chunks_exact(2)
                    .map(|b| f16_to_f32(u16::from_le_bytes([b[0], b[1]])))
                    .collect(),
            ),
            Dtype::BF16 => F32Data::Owned(
                raw.chunks_exact(2)
                    .map(|b| f32::from_bits(u32::from(u16::from_le_bytes([b[0], b[1]])) << 16))
                    .collect(),
            ),
            other => return Err(self.dtype_error(name, other, "F32 (or F16/BF16)")),
        };
        Ok(F32Tensor {
            data,
            shape: entry.shape.clone(),
        })
    }

    /// A weight: like [`TensorFile::f32`], but every value must be finite.
    ///
    /// Non-finite weights are rejected rather than warned about: a single NaN
    /// would silently poison every output downstream of it.
    pub fn finite_f32(&self, name: &str) -> Result<F32Tensor> {
        let tensor = self.f32(name)?;
        if let Some(index) = tensor.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite {
                origin: self.origin.clone(),
                tensor: name.to_string(),
                index,
            });
        }
        Ok(tensor)
    }

    /// An integer tensor (I64, or I32 widened) copied out.
    pub fn i64(&self, name: &str) -> Result<(Vec<i64>, Vec<usize>)> {
        let entry = self.entry(name)?;
        let raw = &self.storage.bytes()[entry.bytes.clone()];
        let values = match entry.dtype {
            Dtype::I64 => raw
                .chunks_exact(8)
                .map(|b| i64::from_le_bytes(b.try_into().expect("chunk of 8")))
                .collect(),
            Dtype::I32 => raw
                .chunks_exact(4)
                .map(|b| i64::from(i32::from_le_bytes(b.try_into().expect("chunk of 4"))))
                .collect(),
            other => return Err(self.dtype_error(name, other, "I64 (or I32)")),
        };
        Ok((values, entry.shape.clone()))
    }
}

/// Reads a whole regular file of at most [`limits::MAX_TENSOR_FILE_BYTES`]
/// (weights or case), with a fallible reservation.
pub fn read_bounded(path: &Path) -> Result<Vec<u8>> {
    let (file, len) = open_regular(path)?;
    let io = |source| Error::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut bytes = Vec::new();
    bytes
        .try_reserve_exact(len as usize)
        .map_err(|e| io(std::io::Error::new(std::io::ErrorKind::OutOfMemory, e)))?;
    // Bounded: a file growing while being read stops past the limit.
    let mut bounded = std::io::Read::take(file, limits::MAX_TENSOR_FILE_BYTES + 1);
    std::io::Read::read_to_end(&mut bounded, &mut bytes).map_err(io)?;
    if bytes.len() as u64 > limits::MAX_TENSOR_FILE_BYTES {
        return Err(too_large(path));
    }
    Ok(bytes)
}

/// Opens a regular file of at most [`limits::MAX_TENSOR_FILE_BYTES`].
fn open_regular(path: &Path) -> Result<(std::fs::File, u64)> {
    let io = |source| Error::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    let meta = file.metadata().map_err(io)?;
    if !meta.is_file() {
        return Err(io(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "not a regular file (a directory?); expected a safetensors file",
        )));
    }
    if meta.len() > limits::MAX_TENSOR_FILE_BYTES {
        return Err(too_large(path));
    }
    Ok((file, meta.len()))
}

fn too_large(path: &Path) -> Error {
    Error::Format {
        origin: path.display().to_string(),
        problem: format!(
            "larger than the limit of {} bytes",
            limits::MAX_TENSOR_FILE_BYTES
        ),
    }
}

/// The first tensor (in data order, as safetensors validates) whose byte
/// length disagrees with its shape and dtype; `None` when the header does
/// not even parse as JSON.
fn inconsistent_tensor(buffer: &[u8]) -> Option<String> {
    let len = u64::from_le_bytes(buffer.get(..8)?.try_into().ok()?);
    let header = buffer.get(8..8usize.checked_add(usize::try_from(len).ok()?)?)?;
    let header: serde_json::Map<String, serde_json::Value> = serde_json::from_slice(header).ok()?;
    let mut bad = Vec::new();
    for (name, info) in header.iter().filter(|(name, _)| *name != "__metadata__") {
        let bits: u64 = match info.get("dtype")?.as_str()? {
            "BOOL" | "U8" | "I8" | "F8_E5M2" | "F8_E4M3" | "F8_E8M0" => 8,
            "I16" | "U16" | "F16" | "BF16" => 16,
            "I32" | "U32" | "F32" => 32,
            "I64" | "U64" | "F64" => 64,
            "F4" => 4,
            "F6_E2M3" | "F6_E3M2" => 6,
            _ => continue,
        };
        let offsets = info.get("data_offsets")?.as_array()?;
        let (start, end) = (offsets.first()?.as_u64()?, offsets.get(1)?.as_u64()?);
        let elements = info
            .get("shape")?
            .as_array()?
            .iter()
            .try_fold(1u64, |n, d| n.checked_mul(d.as_u64()?));
        let fits = elements
            .and_then(|n| n.checked_mul(bits))
            .is_some_and(|b| b % 8 == 0 && end.checked_sub(start) == Some(b / 8));
        if !fits {
            bad.push((start, name.clone()));
        }
    }
    bad.into_iter().min().map(|(_, name)| name)
}

enum F32Data {
    Mapped {
        storage: Arc<Storage>,
        bytes: Range<usize>,
    },
    Owned(Vec<f32>),
}

/// An f32 tensor with its shape, row-major (C order) as PyTorch stores it.
pub struct F32Tensor {
    data: F32Data,
    shape: Vec<usize>,
}

impl F32Tensor {
    /// A tensor computed at load time (for example a BatchNorm-folded weight).
    pub fn owned(values: Vec<f32>, shape: Vec<usize>) -> Self {
        debug_assert_eq!(values.len(), shape.iter().product::<usize>());
        F32Tensor {
            data: F32Data::Owned(values),
            shape,
        }
    }

    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// Takes the values out as an owned vector (copying only if mapped).
    pub fn into_vec(self) -> Vec<f32> {
        match self.data {
            F32Data::Owned(values) => values,
            F32Data::Mapped { .. } => self.to_vec(),
        }
    }
}

impl Deref for F32Tensor {
    type Target = [f32];

    fn deref(&self) -> &[f32] {
        match &self.data {
            F32Data::Owned(values) => values,
            F32Data::Mapped { storage, bytes } => {
                let raw = &storage.bytes()[bytes.clone()];
                // SAFETY: `f32()` only builds a mapped tensor when the range is
                // 4-byte aligned, its length a multiple of 4 (the header was
                // validated against the F32 dtype) and the target little-endian;
                // every bit pattern is a valid f32; the storage outlives the
                // borrow through the Arc held here.
                unsafe { std::slice::from_raw_parts(raw.as_ptr().cast::<f32>(), raw.len() / 4) }
            }
        }
    }
}

/// IEEE half to single precision, exact for every input.
fn f16_to_f32(bits: u16) -> f32 {
    let sign = u32::from(bits >> 15) << 31;
    let exponent = u32::from((bits >> 10) & 0x1f);
    let mantissa = u32::from(bits & 0x3ff);
    let magnitude = match (exponent, mantissa) {
        (0, 0) => 0,
        (0, m) => {
            // Subnormal half: renormalise into a normal single.
            let shift = m.leading_zeros() - 21;
            let m = (m << shift) & 0x3ff;
            ((113 - shift) << 23) | (m << 13)
        }
        (0x1f, m) => 0x7f80_0000 | (m << 13),
        (e, m) => ((e + 112) << 23) | (m << 13),
    };
    f32::from_bits(sign | magnitude)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn half_precision_widening_matches_known_values() {
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x3555), 0.333_251_95);
        assert_eq!(f16_to_f32(0x0001), 2f32.powi(-24));
        assert_eq!(f16_to_f32(0x03ff), 1023.0 * 2f32.powi(-24));
        assert_eq!(f16_to_f32(0x7bff), 65504.0);
        assert!(f16_to_f32(0x7c00).is_infinite());
        assert!(f16_to_f32(0x7e00).is_nan());
        assert_eq!(f16_to_f32(0x8000).to_bits(), (-0.0f32).to_bits());
    }
}
