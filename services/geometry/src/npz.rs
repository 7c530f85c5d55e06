//! A small reader of NumPy's `.npz` (a zip of `.npy` files): floating-point and integer arrays,
//! C or Fortran order, as written by `np.savez` and `np.savez_compressed`. Enough to bring in a
//! calibration exported from the reference implementation; not a general NumPy reader.

use std::collections::BTreeMap;
use std::io::Read;

/// One array: its shape and its values in row-major (C) order.
#[derive(Debug, Clone, PartialEq)]
pub struct NpyArray {
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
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
    let n: usize = shape.iter().product();
    let body = &b[start + header_len..];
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
        other => {
            return Err(format!(
                "unsupported dtype {other} (expected float64, float32, int64 or int32)"
            ));
        }
    };
    if body.len() < n * size {
        return Err(format!(
            "truncated data: {} bytes for {n} values of {size} bytes",
            body.len()
        ));
    }
    let mut data: Vec<f64> = body[..n * size].chunks_exact(size).map(read).collect();
    if fortran && shape.len() == 2 {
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
    Ok(NpyArray { shape, data })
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
        let shape_text = match shape.len() {
            1 => format!("({},)", shape[0]),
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
            format!("{{'descr': '<f8', 'fortran_order': False, 'shape': {shape_text}, }}");
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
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
                data: vec![0.5, -1.0]
            }
        );
        assert!(read_npz(b"not a zip").is_err());
        assert!(parse_npy(b"\x93NUMPY\x01\x00\x05\x00{'de").is_err());
    }
}
