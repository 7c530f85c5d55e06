//! A small reader and writer of NumPy's `.npz` (a zip of `.npy` files): floating-point,
//! integer, boolean and text (`<U`) arrays, C or Fortran order, as written by `np.savez` and
//! `np.savez_compressed`. Enough to bring in a calibration exported from the reference
//! implementation and to write the demonstration datasets that numpy and PyTorch load without
//! custom code; not a general NumPy reader.

use std::collections::BTreeMap;
use std::io::Read;

/// One array: its shape and its values in row-major (C) order: numbers in `data`, or, for a
/// text array (`<U`), its strings in `text` (and `data` empty).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct NpyArray {
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
    pub text: Vec<String>,
}

/// Reads every array of an `.npz`; keys are the member names without `.npy`.
pub fn read_npz(bytes: &[u8]) -> Result<BTreeMap<String, NpyArray>, String> {
    let mut zip = zip::ZipArchive::new(std::io::Cursor::new(bytes))
        .map_err(|e| format!("not an .npz (zip) file: {e}"))?;
    let mut out = BTreeMap::new();
    for i in 0..zip.len() {
        let mut f = zip
            .by_index(i)
            .map_err(|e| format!("zip member {i}: {e}"))?;
        let name = f.name().to_owned();
        let Some(key) = name.strip_suffix(".npy") else {
            continue;
        };
        let mut buf = Vec::new();
        f.read_to_end(&mut buf)
            .map_err(|e| format!("{name}: {e}"))?;
        out.insert(
            key.to_owned(),
            parse_npy(&buf).map_err(|e| format!("{name}: {e}"))?,
        );
    }
    Ok(out)
}

/// Parses one `.npy` file.
pub fn parse_npy(b: &[u8]) -> Result<NpyArray, String> {
    if b.len() < 10 || &b[..6] != b"\x93NUMPY" {
        return Err("not a .npy array (bad magic)".into());
    }
    let major = b[6];
    let (header_len, start) = match major {
        1 => (u16::from_le_bytes([b[8], b[9]]) as usize, 10),
        2 | 3 => {
            if b.len() < 12 {
                return Err("truncated header".into());
            }
            (u32::from_le_bytes([b[8], b[9], b[10], b[11]]) as usize, 12)
        }
        v => return Err(format!("unsupported .npy version {v}")),
    };
    let header = b.get(start..start + header_len).ok_or("truncated header")?;
    let header = std::str::from_utf8(header).map_err(|_| "header is not text")?;
    let descr = dict_value(header, "descr").ok_or("header has no 'descr'")?;
    let descr = descr.trim_matches(|c| c == '\'' || c == '"');
    let fortran =
        dict_value(header, "fortran_order").ok_or("header has no 'fortran_order'")? == "True";
    let shape_text = dict_value(header, "shape").ok_or("header has no 'shape'")?;
    let shape: Vec<usize> = shape_text
        .trim_matches(|c| c == '(' || c == ')')
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().map_err(|_| format!("bad shape {shape_text}")))
        .collect::<Result<_, _>>()?;
    // A crafted header may declare any shape: every size is computed checked, and the data
    // must be in the file before anything is allocated for it.
    let n = shape
        .iter()
        .try_fold(1usize, |n, &d| n.checked_mul(d))
        .ok_or_else(|| format!("shape {shape_text} has too many values"))?;
    let body = &b[start + header_len..];
    if let Some(chars) = descr.strip_prefix("<U") {
        let chars: usize = chars.parse().map_err(|_| format!("bad dtype {descr}"))?;
        // Each size checked, the item's too: an empty array of a huge string type
        // overflowed here (found by the 10^6 run in an overflow-checked build).
        let item = chars
            .checked_mul(4)
            .ok_or_else(|| format!("dtype {descr} has too many bytes per item"))?;
        let bytes = n
            .checked_mul(item)
            .ok_or_else(|| format!("shape {shape_text} of {descr} has too many bytes"))?;
        if chars == 0 && n > body.len() {
            return Err(format!(
                "shape {shape_text} of empty strings is larger than the file"
            ));
        }
        let text = body
            .get(..bytes)
            .ok_or("truncated text data")?
            .chunks_exact(item.max(1))
            .map(|c| {
                c.chunks_exact(4)
                    .map(|u| u32::from_le_bytes(u.try_into().expect("4 bytes")))
                    .take_while(|&u| u != 0)
                    .map(|u| char::from_u32(u).ok_or_else(|| format!("bad character {u:#x}")))
                    .collect::<Result<String, String>>()
            })
            .collect::<Result<Vec<_>, _>>()?;
        return Ok(NpyArray {
            shape,
            data: Vec::new(),
            text: if chars == 0 {
                vec![String::new(); n]
            } else {
                text
            },
        });
    }
    let (size, read): (usize, fn(&[u8]) -> f64) = match descr {
        "<f8" => (8, |c| f64::from_le_bytes(c.try_into().expect("8 bytes"))),
        "<f4" => (4, |c| {
            f32::from_le_bytes(c.try_into().expect("4 bytes")) as f64
        }),
        "<i8" => (8, |c| {
            i64::from_le_bytes(c.try_into().expect("8 bytes")) as f64
        }),
        "<i4" => (4, |c| {
            i32::from_le_bytes(c.try_into().expect("4 bytes")) as f64
        }),
        "|b1" | "|u1" => (1, |c| f64::from(c[0])),
        other => {
            return Err(format!(
                "unsupported dtype {other} (expected float64, float32, int64, int32, bool, \
                 uint8 or text)"
            ));
        }
    };
    let bytes = n
        .checked_mul(size)
        .ok_or_else(|| format!("shape {shape_text} has too many bytes"))?;
    if body.len() < bytes {
        return Err(format!(
            "truncated data: {} bytes for {n} values of {size} bytes",
            body.len()
        ));
    }
    let mut data: Vec<f64> = body[..bytes].chunks_exact(size).map(read).collect();
    // No values, nothing to reorder: a shape of (2^64 - 1, 0) would loop over its rows.
    if fortran && shape.len() == 2 && n > 0 {
        let (r, c) = (shape[0], shape[1]);
        let mut t = vec![0.0; n];
        for i in 0..r {
            for j in 0..c {
                t[i * c + j] = data[j * r + i];
            }
        }
        data = t;
    } else if fortran && shape.len() > 2 {
        return Err("Fortran-ordered arrays of more than 2 dimensions are not supported".into());
    }
    Ok(NpyArray {
        shape,
        data,
        text: Vec::new(),
    })
}

/// An element type the writer stores: its NumPy `descr` and its little-endian bytes.
pub trait NpyElement: Copy {
    const DESCR: &'static str;
    fn put(self, out: &mut Vec<u8>);
}

macro_rules! npy_element {
    ($t:ty, $descr:literal) => {
        impl NpyElement for $t {
            const DESCR: &'static str = $descr;
            fn put(self, out: &mut Vec<u8>) {
                out.extend_from_slice(&self.to_le_bytes());
            }
        }
    };
}
npy_element!(f64, "<f8");
npy_element!(f32, "<f4");
npy_element!(i64, "<i8");
npy_element!(i32, "<i4");

impl NpyElement for bool {
    const DESCR: &'static str = "|b1";
    fn put(self, out: &mut Vec<u8>) {
        out.push(u8::from(self));
    }
}

/// Writes an `.npz` (uncompressed members, as `np.savez`) into memory.
pub struct NpzWriter {
    zip: zip::ZipWriter<std::io::Cursor<Vec<u8>>>,
}

impl Default for NpzWriter {
    fn default() -> Self {
        NpzWriter {
            zip: zip::ZipWriter::new(std::io::Cursor::new(Vec::new())),
        }
    }
}

impl NpzWriter {
    /// Adds `name` with `shape` (`[]` for a scalar) and its values in row-major order.
    pub fn array<T: NpyElement>(&mut self, name: &str, shape: &[usize], data: &[T]) {
        assert_eq!(shape.iter().product::<usize>(), data.len(), "{name}: shape");
        let mut out = npy_header(T::DESCR, shape);
        out.reserve(data.len() * 8);
        for v in data {
            v.put(&mut out);
        }
        self.member(name, &out);
    }

    /// Adds a text array (`<U`, what `np.array(["a", "b"])` is); `shape` `[]` for one string.
    pub fn text(&mut self, name: &str, shape: &[usize], values: &[&str]) {
        assert_eq!(
            shape.iter().product::<usize>(),
            values.len(),
            "{name}: shape"
        );
        let chars = values
            .iter()
            .map(|v| v.chars().count())
            .max()
            .unwrap_or(0)
            .max(1);
        let mut out = npy_header(&format!("<U{chars}"), shape);
        for v in values {
            let n = v.chars().count();
            for c in v.chars() {
                out.extend_from_slice(&(c as u32).to_le_bytes());
            }
            out.extend(std::iter::repeat_n(0u8, 4 * (chars - n)));
        }
        self.member(name, &out);
    }

    fn member(&mut self, name: &str, bytes: &[u8]) {
        // Writing into memory cannot fail but for a name used twice, a mistake of the caller.
        self.zip
            .start_file(
                format!("{name}.npy"),
                zip::write::SimpleFileOptions::default()
                    .compression_method(zip::CompressionMethod::Stored),
            )
            .expect("a new zip member");
        std::io::Write::write_all(&mut self.zip, bytes).expect("in memory");
    }

    /// The bytes of the whole file.
    pub fn finish(self) -> Vec<u8> {
        self.zip.finish().expect("in memory").into_inner()
    }
}

/// A version 1 `.npy` header, padded so the data starts at a multiple of 64 bytes.
fn npy_header(descr: &str, shape: &[usize]) -> Vec<u8> {
    let shape_text = match shape {
        [] => "()".to_owned(),
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut header =
        format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_text}, }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out
}

/// The text of `key`'s value in a Python dict literal (good enough for NumPy's headers).
fn dict_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let at = header.find(&format!("'{key}'"))? + key.len() + 2;
    let rest = header[at..].trim_start().strip_prefix(':')?.trim_start();
    let end = if rest.starts_with('(') {
        rest.find(')')? + 1
    } else {
        rest.find(',').or_else(|| rest.find('}'))?
    };
    Some(rest[..end].trim())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A `.npy` of float64 values, as NumPy writes it (version 1, C order).
    pub fn npy_f64(shape: &[usize], data: &[f64]) -> Vec<u8> {
        let mut out = npy_header("<f8", shape);
        for v in data {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out
    }

    /// An `.npz` of the given members.
    pub fn npz(members: &[(&str, Vec<u8>)]) -> Vec<u8> {
        let mut w = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
        for (name, bytes) in members {
            w.start_file(
                format!("{name}.npy"),
                zip::write::SimpleFileOptions::default(),
            )
            .unwrap();
            std::io::Write::write_all(&mut w, bytes).unwrap();
        }
        w.finish().unwrap().into_inner()
    }

    #[test]
    fn reads_arrays_back() {
        let bytes = npz(&[
            (
                "cam_1/int",
                npy_f64(&[3, 3], &[1., 2., 3., 4., 5., 6., 7., 8., 9.]),
            ),
            ("v", npy_f64(&[2], &[0.5, -1.0])),
        ]);
        let arrays = read_npz(&bytes).unwrap();
        assert_eq!(arrays["cam_1/int"].shape, vec![3, 3]);
        assert_eq!(arrays["cam_1/int"].data[5], 6.0);
        assert_eq!(
            arrays["v"],
            NpyArray {
                shape: vec![2],
                data: vec![0.5, -1.0],
                text: Vec::new(),
            }
        );
        assert!(read_npz(b"not a zip").is_err());
        assert!(parse_npy(b"\x93NUMPY\x01\x00\x05\x00{'de").is_err());
    }

    /// A `.npy` whose header says `descr` and `shape` (text as NumPy writes it), with `body`.
    fn crafted(descr: &str, shape: &str, body: &[u8]) -> Vec<u8> {
        let header =
            format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}\n");
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        out.extend_from_slice(body);
        out
    }

    #[test]
    fn an_empty_array_of_a_string_type_too_large_for_a_word_is_an_error_not_a_panic() {
        let mut b = npy_header("<U9223372036854775807", &[0]);
        b.extend_from_slice(&[0; 16]);
        let e = parse_npy(&b).unwrap_err();
        assert!(e.contains("too many bytes per item"), "{e}");
    }

    #[test]
    fn a_shape_whose_size_overflows_is_an_error_not_a_panic() {
        // 2^32 x 2^32 values wrap to 0 in 64 bits: before, an empty array "of" that shape, and
        // the caller then indexed out of bounds; 2^62 x 8 bytes wrapped the byte count.
        let cases = [
            ("<f8", "(4294967296, 4294967296)"),
            ("<f8", "(4611686018427387904,)"),
            ("<f4", "(18446744073709551615, 2)"),
            ("<U4", "(4611686018427387904,)"),
            ("<U4611686018427387904", "(4,)"),
            ("<U0", "(1000000000000,)"),
        ];
        for (descr, shape) in cases {
            let e = parse_npy(&crafted(descr, shape, &[0u8; 64])).unwrap_err();
            assert!(
                e.contains("too many") || e.contains("truncated") || e.contains("larger"),
                "{descr} {shape}: {e}"
            );
        }
        // The same shapes as an .npz member: the error names the member.
        let e = read_npz(&npz(&[(
            "big",
            crafted("<f8", "(4294967296, 4294967296)", &[]),
        )]))
        .unwrap_err();
        assert!(e.starts_with("big.npy: "), "{e}");
    }

    #[test]
    fn an_empty_fortran_array_of_huge_rows_is_read_at_once() {
        // Found by the fuzzer: the Fortran reordering looped over 2^64 - 1 empty rows.
        let mut b = crafted("<f8", "(18446744073709551615, 0)", &[]);
        let at = b.windows(5).position(|w| w == b"False").unwrap();
        b.splice(at..at + 5, b"True ".iter().copied());
        let a = parse_npy(&b).unwrap();
        assert_eq!(a.data.len(), 0);
    }

    #[test]
    fn a_declared_shape_is_what_the_array_holds() {
        let a = parse_npy(&crafted("<f8", "(2, 0, 3)", &[])).unwrap();
        assert_eq!((a.shape.clone(), a.data.len()), (vec![2, 0, 3], 0));
        let e = parse_npy(&crafted("<f8", "(2, 3)", &[0u8; 40])).unwrap_err();
        assert!(e.contains("truncated"), "{e}");
    }

    #[test]
    fn what_the_writer_writes_reads_back_with_its_types_and_shapes() {
        let mut w = NpzWriter::default();
        w.array("points", &[2, 1, 3], &[1.5f32, 2.0, -3.0, 4.0, 5.0, 6.25]);
        w.array("ends", &[2], &[3i64, 7]);
        w.array("valid", &[3], &[true, false, true]);
        w.array("scale", &[], &[0.25f64]);
        w.text("names", &[2], &["demo_000", "démo_1"]);
        w.text("meta", &[], &["{\"format\": 1}"]);
        let arrays = read_npz(&w.finish()).unwrap();
        assert_eq!(arrays["points"].shape, vec![2, 1, 3]);
        assert_eq!(arrays["points"].data[5], 6.25);
        assert_eq!(arrays["ends"].data, vec![3.0, 7.0]);
        assert_eq!(arrays["valid"].data, vec![1.0, 0.0, 1.0]);
        assert_eq!(arrays["scale"].shape, Vec::<usize>::new());
        assert_eq!(arrays["scale"].data, vec![0.25]);
        assert_eq!(arrays["names"].text, vec!["demo_000", "démo_1"]);
        assert_eq!(arrays["meta"].text, vec!["{\"format\": 1}"]);
    }
}
