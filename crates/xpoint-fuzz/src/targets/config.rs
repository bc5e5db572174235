//! Experiment configs as every command loads them (`--config FILE`).

use std::path::Path;

use xpoint_core::config::component_type;
use xpoint_core::BuildContext;
use xpoint_train::ExperimentConfig;

pub(super) fn run(_: &[u8], path: &Path) -> bool {
    let Ok(cfg) = ExperimentConfig::from_file(path) else {
        return false;
    };
    // The resolved config is written beside every output and read back by later commands,
    // so what passed validation once must pass again, unchanged.
    if let Ok(yaml) = cfg.to_yaml() {
        let back = ExperimentConfig::from_yaml_str_at(&yaml, path);
        let again = back.as_ref().map(|b| b.to_yaml());
        match again {
            Ok(Ok(text)) => assert_eq!(text, yaml, "the resolved config changed on reading"),
            Ok(Err(e)) => panic!("the re-read config cannot be written: {e}"),
            Err(e) => panic!("the resolved config does not read back: {e}\n{yaml}"),
        }
    }
    // Building a network is slow and its weights files are absent here; the classical
    // pipelines are built as the commands build them.
    let learned = component_type(&cfg.infer.detector).is_ok_and(|t| t == "learned");
    if !learned && cfg.model.is_none() {
        let ctx = BuildContext {
            base_dir: path.parent().map(Path::to_path_buf),
            ..BuildContext::default()
        };
        let _ = cfg.build_pipeline(&ctx);
    }
    true
}
