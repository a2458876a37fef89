//! The extension's allocator settings: mimalloc's purge delay (see [`PURGE_DELAY_MS`]).
#![allow(unsafe_code)]

/// `mi_option_purge_delay` in the `mi_option_e` enum of the mimalloc that `libmimalloc-sys` bundles
/// (`v3/include/mimalloc.h`; the sys crate names no constant for it). A test checks the index against
/// the option's documented default.
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// How long mimalloc keeps freed memory committed before it returns it to the kernel, in milliseconds,
/// unless the user sets `MIMALLOC_PURGE_DELAY` themselves.
///
/// With mimalloc's default (1 s) a reader streaming frames kept giving its freed image and chunk buffers
/// back and faulting them in again as zeroed 2 MiB transparent huge pages: 4-6 page faults per full-size
/// frame in order, against 0.3-0.9 with 10 s (25 s runs on the 2-core Zen 4 VM), and 2-6 % less CPU per
/// frame in interleaved runs. An idle process still hands the memory back, 10 s later.
pub const PURGE_DELAY_MS: i64 = 10_000;

/// Applies [`PURGE_DELAY_MS`] (called once, when the module is imported).
pub fn configure_allocator() {
    if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
        // SAFETY: `mi_option_set` only stores the value of an option index that exists (see the test).
        unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, PURGE_DELAY_MS as _) };
    }
}

/// The current value of mimalloc's purge delay (milliseconds).
#[cfg(test)]
#[allow(clippy::useless_conversion)] // `c_long` is `i64` here, `i32` on Windows
fn purge_delay_ms() -> i64 {
    // SAFETY: reads an option index that exists (see the test).
    i64::from(unsafe { libmimalloc_sys::mi_option_get(MI_OPTION_PURGE_DELAY) })
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_purge_delay_index_is_mimallocs_purge_delay_and_import_sets_it() {
        if std::env::var_os("MIMALLOC_PURGE_DELAY").is_some() {
            eprintln!("skipped: MIMALLOC_PURGE_DELAY is set in the environment");
            return;
        }
        // v3's documented default (`options.c`: `{ 1000, ..., purge_delay }`), unique among its options.
        assert_eq!(super::purge_delay_ms(), 1000, "option 15 is not mimalloc's purge delay");
        super::configure_allocator();
        assert_eq!(super::purge_delay_ms(), super::PURGE_DELAY_MS);
    }
}
