//! Crops of the shipped sample images, shared by the integration tests.

// Helpers outside #[test] functions are test code too.
#![allow(clippy::unwrap_used)]

use xpoint_core::Image;

/// A `w × h` gray crop at `(x0, y0)` of a shipped image, so the debug build stays quick.
pub fn crop(path: &str, x0: usize, y0: usize, w: usize, h: usize) -> Image {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let img = Image::load(root.join(path)).unwrap().to_gray();
    let data = (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .map(|(x, y)| img.get(x + x0, y + y0, 0))
        .collect();
    Image::from_gray(w, h, data).unwrap()
}
