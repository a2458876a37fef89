//! Minimal `.npy` (NumPy format 1.0–3.0) reading and writing for float32 2-D arrays, C order.

use anyhow::{Context, bail};

/// A 2-D float32 array read from a `.npy` file: `data[i * shape.1 + j]`.
pub struct Npy2 {
    pub shape: (usize, usize),
    pub data: Vec<f32>,
}

pub fn read_f32_2d(path: &std::path::Path) -> anyhow::Result<Npy2> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    parse_f32_2d(&bytes).with_context(|| format!("{} is not a 2-D float32 .npy", path.display()))
}

pub fn parse_f32_2d(bytes: &[u8]) -> anyhow::Result<Npy2> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        bail!("missing the NUMPY magic");
    }
    let major = bytes[6];
    let (header_len, start) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 => {
            if bytes.len() < 12 {
                bail!("truncated header");
            }
            (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12)
        }
        v => bail!("unsupported .npy version {v}"),
    };
    let header = bytes.get(start..start + header_len).context("truncated header")?;
    let header = std::str::from_utf8(header).context("header is not text")?;
    let descr = field(header, "descr").context("no descr")?;
    if !(descr.contains("<f4") || descr.contains("=f4")) {
        bail!("dtype {descr} is not little-endian float32");
    }
    if field(header, "fortran_order").is_some_and(|v| v.trim().starts_with("True")) {
        bail!("Fortran-order arrays are not supported");
    }
    let shape = field(header, "shape").context("no shape")?;
    let dims: Vec<usize> = shape
        .trim()
        .trim_start_matches('(')
        .split(')')
        .next()
        .unwrap_or("")
        .split(',')
        .filter(|s| !s.trim().is_empty())
        .map(|s| s.trim().parse::<usize>())
        .collect::<Result<_, _>>()
        .context("bad shape")?;
    if dims.len() != 2 {
        bail!("shape {dims:?} is not 2-D");
    }
    let n = dims[0] * dims[1];
    let body = &bytes[start + header_len..];
    if body.len() < n * 4 {
        bail!("data has {} bytes, the shape needs {}", body.len(), n * 4);
    }
    let data = body[..n * 4].chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    Ok(Npy2 { shape: (dims[0], dims[1]), data })
}

fn field<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let at = header.find(&format!("'{key}'"))?;
    let rest = &header[at + key.len() + 2..];
    let colon = rest.find(':')?;
    Some(&rest[colon + 1..])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy_bytes(shape: (usize, usize), data: &[f32]) -> Vec<u8> {
        let mut header =
            format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({}, {}), }}", shape.0, shape.1);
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

    #[test]
    fn parses_what_numpy_writes() {
        let bytes = npy_bytes((2, 3), &[1.0, 2.0, 3.0, 4.0, 5.0, 6.5]);
        let a = parse_f32_2d(&bytes).unwrap();
        assert_eq!(a.shape, (2, 3));
        assert_eq!(a.data, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.5]);
    }

    #[test]
    fn rejects_bad_files() {
        assert!(parse_f32_2d(b"hello").is_err());
        let mut bytes = npy_bytes((2, 3), &[1.0; 6]);
        bytes.truncate(bytes.len() - 3);
        assert!(parse_f32_2d(&bytes).is_err());
    }
}
