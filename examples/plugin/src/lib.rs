//! A third-party matcher for xpoint, defined and registered entirely outside xpoint's own crates:
//! nearest neighbours under the L1 (Manhattan) distance with Lowe's ratio test.
//!
//! It shows the whole plugin contract: a plain config struct with `Default` and
//! `deny_unknown_fields`, a typetag implementation of the slot's config trait, a runtime type
//! implementing the runtime trait, and a catalog entry. Linking the crate (`use
//! xpoint_plugin_example as _;`) is all an application needs to do.

use serde::{Deserialize, Serialize};
use xpoint_core::registry::{BuildContext, MatcherConfig};
use xpoint_core::{Error, Features, Match, Matcher, Matches, Result};

/// Config of the `l1_ratio` matcher.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct L1RatioConfig {
    /// Keep a match only if best < ratio × second best (Lowe's test); 1 disables it.
    pub ratio: f32,
}

impl Default for L1RatioConfig {
    fn default() -> Self {
        L1RatioConfig { ratio: 0.9 }
    }
}

xpoint_core::component! {
    name: "l1_ratio",
    summary: "nearest neighbours under L1 distance with Lowe's ratio test (plugin example)",
    example: "type: l1_ratio\nratio: 0.9\n",
    impl MatcherConfig for L1RatioConfig {
        fn validate(&self, _ctx: &BuildContext) -> Result<()> {
            if !(self.ratio > 0.0 && self.ratio <= 1.0) {
                return Err(Error::invalid("ratio", self.ratio, "must be in (0, 1]"));
            }
            Ok(())
        }

        fn build(&self, ctx: &BuildContext) -> Result<Box<dyn Matcher>> {
            self.validate(ctx)?;
            Ok(Box::new(L1RatioMatcher { ratio: self.ratio }))
        }
    }
}

/// The runtime matcher.
#[derive(Debug)]
pub struct L1RatioMatcher {
    ratio: f32,
}

impl Matcher for L1RatioMatcher {
    fn match_features(&self, first: &Features, second: &Features) -> Result<Matches> {
        if first.is_empty() || second.is_empty() {
            return Ok(Matches::default());
        }
        let (Some(da), Some(db)) = (&first.descriptors, &second.descriptors) else {
            return Err(Error::msg(
                "l1_ratio needs descriptors in both feature sets",
            ));
        };
        if da.dim() != db.dim() {
            return Err(Error::SizeMismatch {
                what: format!("descriptor dims {} and {}", da.dim(), db.dim()),
            });
        }
        let mut matches = Vec::new();
        for q in 0..da.len() {
            let (mut best, mut second_best, mut best_j) = (f32::INFINITY, f32::INFINITY, 0);
            for j in 0..db.len() {
                let d: f32 = da
                    .row(q)
                    .iter()
                    .zip(db.row(j))
                    .map(|(a, b)| (a - b).abs())
                    .sum();
                if d < best {
                    second_best = best;
                    best = d;
                    best_j = j;
                } else if d < second_best {
                    second_best = d;
                }
            }
            if self.ratio >= 1.0 || best < self.ratio * second_best {
                matches.push(Match {
                    query: q,
                    train: best_j,
                    distance: best,
                });
            }
        }
        Ok(Matches { matches })
    }
}
