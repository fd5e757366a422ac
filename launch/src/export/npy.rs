//! NumPy `.npy` files (format version 1.0): a small text header, then the
//! array's bytes, C order, little endian. `numpy.load(path, mmap_mode="r")`
//! maps them without reading.

use std::io::Write;
use std::path::{Path, PathBuf};

/// The header of an array of `descr` (`<f4`, `|u1`, `<i4`, `|S32`...) and
/// `shape`, padded so the data starts on a 64-byte boundary.
pub fn header(descr: &str, shape: &[usize]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let mut dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    // magic (6) + version (2) + length (2) + dict + '\n' to a multiple of 64.
    let total = (10 + dict.len() + 1).div_ceil(64) * 64;
    while 10 + dict.len() + 1 < total {
        dict.push(' ');
    }
    dict.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out
}

/// A header padded to exactly `total` bytes (a multiple of 64), so the
/// data can be written first and the header last; `None` if it does not
/// fit.
pub fn header_sized(descr: &str, shape: &[usize], total: usize) -> Option<Vec<u8>> {
    let mut h = header(descr, shape);
    if h.len() > total || !total.is_multiple_of(64) {
        return None;
    }
    // Widen the space padding before the closing newline.
    h.pop();
    h.resize(total - 1, b' ');
    h.push(b'\n');
    let len = (total - 10) as u16;
    h[8..10].copy_from_slice(&len.to_le_bytes());
    Some(h)
}

/// An array written row by row; `finish` checks that every byte came.
pub struct NpyWriter {
    file: std::io::BufWriter<std::fs::File>,
    path: PathBuf,
    expected: u64,
    written: u64,
}

impl NpyWriter {
    /// Creates `path` for an array of `descr`, `shape` with `item` bytes an
    /// element.
    pub fn create(
        path: &Path,
        descr: &str,
        shape: &[usize],
        item: usize,
    ) -> std::io::Result<NpyWriter> {
        let mut file = std::io::BufWriter::with_capacity(1 << 20, std::fs::File::create(path)?);
        file.write_all(&header(descr, shape))?;
        Ok(NpyWriter {
            file,
            path: path.to_path_buf(),
            expected: (shape.iter().product::<usize>() * item) as u64,
            written: 0,
        })
    }

    /// Appends raw element bytes.
    pub fn write(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.written += bytes.len() as u64;
        self.file.write_all(bytes)
    }

    /// Flushes and syncs; an error if the array is not complete.
    pub fn finish(self) -> std::io::Result<()> {
        if self.written != self.expected {
            return Err(std::io::Error::other(format!(
                "{}: wrote {} bytes of an array of {}",
                self.path.display(),
                self.written,
                self.expected
            )));
        }
        let f = self.file.into_inner().map_err(|e| e.into_error())?;
        f.sync_all()
    }
}

/// An element type of an array file.
pub trait Elem: Copy {
    /// NumPy's `descr` of the type.
    const DESCR: &'static str;
    /// Bytes an element.
    const SIZE: usize;
    /// Appends the little-endian bytes.
    fn put(self, out: &mut Vec<u8>);
}

macro_rules! elem {
    ($t:ty, $descr:literal) => {
        impl Elem for $t {
            const DESCR: &'static str = $descr;
            const SIZE: usize = std::mem::size_of::<$t>();
            fn put(self, out: &mut Vec<u8>) {
                out.extend_from_slice(&self.to_le_bytes());
            }
        }
    };
}
elem!(f32, "<f4");
elem!(i32, "<i4");
elem!(i64, "<i8");
elem!(u8, "|u1");

/// Writes a whole array.
pub fn write<T: Elem>(path: &Path, shape: &[usize], values: &[T]) -> std::io::Result<()> {
    let mut w = NpyWriter::create(path, T::DESCR, shape, T::SIZE)?;
    let mut bytes = Vec::with_capacity(values.len() * T::SIZE);
    for v in values {
        v.put(&mut bytes);
    }
    w.write(&bytes)?;
    w.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn headers_are_aligned_and_say_dtype_and_shape() {
        for shape in [vec![7], vec![3, 6, 3], vec![120, 40, 200, 200]] {
            let h = header("<f4", &shape);
            assert_eq!(h.len() % 64, 0);
            assert_eq!(&h[..8], b"\x93NUMPY\x01\x00");
            let len = u16::from_le_bytes([h[8], h[9]]) as usize;
            assert_eq!(len + 10, h.len());
            let text = std::str::from_utf8(&h[10..]).expect("ascii");
            assert!(text.ends_with('\n'));
            assert!(text.contains("'descr': '<f4'"));
        }
        assert!(
            std::str::from_utf8(&header("|u1", &[5])[10..])
                .expect("ascii")
                .contains("'shape': (5,)")
        );
    }

    #[test]
    fn a_sized_header_has_the_size_asked_for() {
        let h = header_sized("|u1", &[14722, 40, 200, 200], 128).expect("fits");
        assert_eq!(h.len(), 128);
        assert_eq!(u16::from_le_bytes([h[8], h[9]]) as usize + 10, 128);
        assert_eq!(h[127], b'\n');
        assert!(header_sized("|u1", &[1; 40], 64).is_none());
    }

    #[test]
    fn an_incomplete_array_is_an_error() {
        let dir = std::env::temp_dir().join(format!("npy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let p = dir.join("a.npy");
        let mut w = NpyWriter::create(&p, "|u1", &[2, 3], 1).expect("create");
        w.write(&[1, 2, 3]).expect("write");
        assert!(w.finish().is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
