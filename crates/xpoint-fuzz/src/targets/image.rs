//! Image files as `xpoint register` and `detect` read them.

use std::path::Path;

use xpoint_core::Image;

/// Files claiming more pixels are skipped: decoding them is slow and reaches no code the
/// smaller ones miss (the decoder's own size limit is tested in xpoint-core).
const MAX_FUZZ_PIXELS: usize = 1 << 22;

/// A small working size, so the shrinking path runs on small files.
const WORKING_PIXELS: usize = 1 << 12;

pub(super) fn run(_: &[u8], path: &Path) -> bool {
    let Ok((w, h)) = Image::dimensions(path) else {
        return false;
    };
    let pixels = w.saturating_mul(h);
    if pixels > MAX_FUZZ_PIXELS {
        return false;
    }
    if pixels > WORKING_PIXELS {
        // With downscaling off, a large file is refused from its header.
        assert!(Image::load_within(path, WORKING_PIXELS, false).is_err());
    }
    let Ok(s) = Image::load_within(path, WORKING_PIXELS, true) else {
        return false;
    };
    let img = &s.image;
    assert!(
        img.width() * img.height() <= WORKING_PIXELS,
        "{w}x{h} not shrunk"
    );
    assert_eq!(
        img.data().len(),
        img.width() * img.height() * img.channels()
    );
    true
}
