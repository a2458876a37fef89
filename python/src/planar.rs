//! Interleaved RGB (H×W×3) → planar (3×H×W), the last pass over every training image (a torch image
//! tensor is planar). With SSSE3 (every x86-64 CPU of the last fifteen years, detected at run time) 16
//! pixels per step by byte shuffles: three 16-byte loads, three shuffles and two ORs per channel plane;
//! elsewhere a portable loop. Both write the same bytes (a test compares them on every length class).
//! For a 640×480 frame the portable loop took 0.36 ms, a third of the JPEG decode before it.
//! The planes are written into uninitialised memory (`MaybeUninit`): every byte is written once, so the
//! output buffer needs no zeroing pass first (a 0.9 MB `memset` per full-size frame).
#![allow(unsafe_code)]

use std::mem::MaybeUninit;

/// Writes the channel planes of the `r.len()` pixels at the start of `px` (interleaved RGB) into `r`, `g`
/// and `b`, every byte of them. `g` and `b` must be as long as `r`, `px` at least three times as long.
pub(crate) fn split(px: &[u8], r: &mut [MaybeUninit<u8>], g: &mut [MaybeUninit<u8>], b: &mut [MaybeUninit<u8>]) {
    let n = r.len();
    assert!(g.len() == n && b.len() == n && px.len() >= 3 * n, "planar split: mismatched buffers");
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("ssse3") {
        // SAFETY: the CPU executes SSSE3, just detected.
        done = unsafe { split_ssse3(px, r, g, b) };
    }
    split_portable(&px[3 * done..3 * n], &mut r[done..], &mut g[done..], &mut b[done..]);
}

/// The definition, pixel by pixel.
pub(crate) fn split_portable(
    px: &[u8],
    r: &mut [MaybeUninit<u8>],
    g: &mut [MaybeUninit<u8>],
    b: &mut [MaybeUninit<u8>],
) {
    for (((p, r), g), b) in px.chunks_exact(3).zip(r).zip(g).zip(b) {
        r.write(p[0]);
        g.write(p[1]);
        b.write(p[2]);
    }
}

/// Interleaved RGB (`n_pixels`×3 bytes at the start of `px`) → a new planar buffer (3×`n_pixels`),
/// written once and never zeroed. `None` if `px` is too short.
pub(crate) fn to_planar_exact(px: &[u8], n_pixels: usize) -> Option<Vec<u8>> {
    let len = n_pixels.checked_mul(3)?;
    if px.len() < len {
        return None;
    }
    let mut out = Vec::<u8>::with_capacity(len);
    let spare = &mut out.spare_capacity_mut()[..len];
    let (r, rest) = spare.split_at_mut(n_pixels);
    let (g, b) = rest.split_at_mut(n_pixels);
    split(px, r, g, b);
    // SAFETY: `split` wrote all `3 n_pixels` bytes (its contract), within the capacity just reserved.
    unsafe { out.set_len(len) };
    Some(out)
}

/// `pshufb` masks, `[channel][source register][output lane]`: output lane `i` of channel `c` is byte
/// `3 i + c` of the 48 source bytes, which sits in register `(3 i + c) / 16` at `(3 i + c) % 16`; lanes
/// the register does not hold get 0x80 (shuffled to zero, then ORed with the other registers' lanes).
const MASKS: [[[u8; 16]; 3]; 3] = {
    let mut m = [[[0x80u8; 16]; 3]; 3];
    let mut c = 0;
    while c < 3 {
        let mut i = 0;
        while i < 16 {
            let s = 3 * i + c;
            m[c][s / 16][i] = (s % 16) as u8;
            i += 1;
        }
        c += 1;
    }
    m
};

/// The whole 16-pixel groups of [`split`]; returns how many pixels it wrote.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "ssse3")]
fn split_ssse3(px: &[u8], r: &mut [MaybeUninit<u8>], g: &mut [MaybeUninit<u8>], b: &mut [MaybeUninit<u8>]) -> usize {
    use std::arch::x86_64::{__m128i, _mm_loadu_si128, _mm_or_si128, _mm_shuffle_epi8, _mm_storeu_si128};
    // SAFETY (all loads and stores below): each pointer comes from a slice or array of exactly 16 bytes;
    // `loadu`/`storeu` have no alignment requirement.
    let load = |s: &[u8; 16]| unsafe { _mm_loadu_si128(s.as_ptr().cast::<__m128i>()) };
    let masks = MASKS.map(|per_reg| per_reg.map(|m| load(&m)));
    let n = r.len() / 16 * 16;
    let mut planes = [r, g, b];
    for j in (0..n).step_by(16) {
        let Some(src) = px.get(3 * j..3 * j + 48) else { return j };
        let x = [0, 16, 32].map(|o| {
            let s: &[u8; 16] = src[o..o + 16].try_into().unwrap_or(&[0; 16]);
            load(s)
        });
        for (plane, m) in planes.iter_mut().zip(&masks) {
            let v = _mm_or_si128(
                _mm_or_si128(_mm_shuffle_epi8(x[0], m[0]), _mm_shuffle_epi8(x[1], m[1])),
                _mm_shuffle_epi8(x[2], m[2]),
            );
            let dst: &mut [MaybeUninit<u8>; 16] = match (&mut plane[j..j + 16]).try_into() {
                Ok(d) => d,
                Err(_) => return j,
            };
            // SAFETY: `dst` is an exclusive borrow of 16 (possibly uninitialised) bytes of the plane; the
            // store initialises them all.
            unsafe { _mm_storeu_si128(dst.as_mut_ptr().cast::<__m128i>(), v) };
        }
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[allow(clippy::needless_range_loop)] // the indices are the definition being checked
    fn masks_pick_each_channel_byte_from_the_right_register() {
        for c in 0..3 {
            for i in 0..16 {
                let s = 3 * i + c;
                for k in 0..3 {
                    let want = if s / 16 == k { (s % 16) as u8 } else { 0x80 };
                    assert_eq!(MASKS[c][k][i], want, "channel {c} lane {i} register {k}");
                }
            }
        }
    }

    /// Runs `f` on the three planes of a 3×`n` buffer prefilled with `fill`, and returns the buffer.
    fn planes(n: usize, fill: u8, f: impl FnOnce(&mut [MaybeUninit<u8>], &mut [MaybeUninit<u8>], &mut [MaybeUninit<u8>])) -> Vec<u8> {
        let mut buf = vec![MaybeUninit::new(fill); 3 * n];
        let (r, rest) = buf.split_at_mut(n);
        let (g, b) = rest.split_at_mut(n);
        f(r, g, b);
        // SAFETY: every element was initialised by the prefill.
        buf.into_iter().map(|x| unsafe { x.assume_init() }).collect()
    }

    #[test]
    fn dispatched_split_equals_the_definition_on_every_length() {
        for n in (0..80).chain([639, 640, 641, 640 * 480]) {
            let px: Vec<u8> = (0..3 * n + 5).map(|i| (i * 31 % 253) as u8).collect();
            let got = planes(n, 0, |r, g, b| split(&px, r, g, b));
            let want = planes(n, 1, |r, g, b| split_portable(&px[..3 * n], r, g, b));
            // Two different prefills: a byte either path left unwritten would differ.
            assert_eq!(got, want, "{n} pixels");
            assert_eq!(got, planes(n, 7, |r, g, b| split(&px, r, g, b)), "{n} pixels: a byte left unwritten");
            assert_eq!(to_planar_exact(&px, n).as_deref(), Some(&got[..]), "{n} pixels");
        }
        assert_eq!(to_planar_exact(&[1, 2, 3, 4, 5], 2), None);
    }
}
