//! End-to-end tests of xpoint live in `tests/`; this library only links the component crates
//! (and the plugin example) so that their registrations are present in every test binary.

use xpoint_detectors as _;
use xpoint_encoders as _;
use xpoint_heads as _;
use xpoint_matchers as _;
use xpoint_plugin_example as _;
use xpoint_train as _;
