//! Links every component crate into the binary so that their registrations (typetag config
//! types and catalog entries) are present. A third-party plugin is added the same way.

use xpoint_detectors as _;
use xpoint_encoders as _;
use xpoint_heads as _;
use xpoint_matchers as _;
use xpoint_train as _;
