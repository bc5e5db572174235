//! Checkpoints as `xpoint convert` reads them (`.pth` or safetensors by extension).

use std::path::Path;

use xpoint_nn::checkpoint::{import_into, map_names, read_checkpoint, KeyTable};
use xpoint_nn::ParamStore;

pub(super) fn run(_: &[u8], path: &Path) -> bool {
    let Ok(ckpt) = read_checkpoint(path) else {
        return false;
    };
    for name in KeyTable::presets() {
        if let Ok(table) = KeyTable::preset(name) {
            let _ = map_names(&ckpt, &table);
        }
    }
    // A store shaped like the seeds' first layers, so shapes are checked on import.
    let store = ParamStore::new(0);
    let built = store
        .scope("encoder.1")
        .conv2d(1, 64, 3, 1, true)
        .and_then(|_| store.scope("encoder.3").batch_norm(64));
    if let (Ok(_), Ok(table)) = (built, KeyTable::preset("xpoint")) {
        let _ = import_into(&store, &ckpt, &table);
    }
    true
}
