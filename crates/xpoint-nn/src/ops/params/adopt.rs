//! Moving a component built into a store of its own into a shared store under another name,
//! so that one component config builds several independent copies (the optical and thermal
//! encoders of a multispectral model) without knowing the names they end up under.

use std::sync::Arc;

use super::{poisoned, ParamStore};
use crate::{Error, Result};

impl ParamStore {
    /// Takes every entry of `other` (variables, buffers and packs, which keep being the same
    /// variables, so layers built on `other` train and load through this store) under the
    /// name with the leading segment `from` replaced by `to` (`encoder.1.weight` →
    /// `encoder_optical.1.weight`). An entry of `other` outside `from.`, or a new name this
    /// store has already, is an error and moves nothing.
    pub fn adopt(&self, other: &ParamStore, from: &str, to: &str) -> Result<()> {
        if Arc::ptr_eq(&self.inner, &other.inner) {
            return Err(Error::msg("parameter store: cannot adopt its own entries"));
        }
        let src = other.inner.lock().map_err(|_| poisoned())?;
        let mut dst = self.inner.lock().map_err(|_| poisoned())?;
        let (old, new) = (format!("{from}."), format!("{to}."));
        let rename = |name: &str| -> Result<String> {
            let rest = name.strip_prefix(&old).ok_or_else(|| {
                Error::msg(format!(
                    "parameter store: `{name}` lies outside `{from}`, so it cannot move to `{to}`"
                ))
            })?;
            let renamed = format!("{new}{rest}");
            if dst.dims(&renamed).is_some() {
                return Err(Error::msg(format!(
                    "parameter store: `{renamed}` exists already"
                )));
            }
            Ok(renamed)
        };
        // Every name checked before anything moves.
        let vars = src
            .vars
            .iter()
            .map(|(k, v)| Ok((rename(k)?, v.clone())))
            .collect::<Result<Vec<_>>>()?;
        let packs = src
            .packs
            .iter()
            .map(|(k, v)| Ok((rename(k)?, v.clone())))
            .collect::<Result<Vec<_>>>()?;
        let mut parts = Vec::with_capacity(src.parts.len());
        for (k, p) in &src.parts {
            let mut p = p.clone();
            p.pack = rename(&p.pack)?;
            parts.push((rename(k)?, p));
        }
        dst.vars.extend(vars);
        dst.packs.extend(packs);
        dst.parts.extend(parts);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::ops::params::PackPart;
    use candle_core::{DType, Device, Tensor};

    #[test]
    fn adopted_entries_are_the_same_variables_under_new_names() {
        let own = ParamStore::new(1);
        let conv = own.scope("encoder").pp(1).conv2d(2, 3, 3, 1, true).unwrap();
        own.scope("encoder")
            .pack("qkv", &[PackPart::Param("q", &[2]), PackPart::Zeros(2)])
            .unwrap();
        let shared = ParamStore::new(2);
        shared.scope("head").pp(0).linear(2, 2).unwrap();
        shared.adopt(&own, "encoder", "encoder_optical").unwrap();
        let names = shared.names().unwrap();
        for n in [
            "encoder_optical.1.weight",
            "encoder_optical.q",
            "head.0.bias",
        ] {
            assert!(names.contains(&n.to_string()), "{names:?}");
        }
        assert!(!names.iter().any(|n| n.starts_with("encoder.")));
        let trainable: Vec<String> = shared
            .trainable()
            .unwrap()
            .into_iter()
            .map(|t| t.0)
            .collect();
        assert!(trainable.contains(&"encoder_optical.qkv".to_string()));
        // Setting through the shared store reaches the layer built on the own store.
        let ones = Tensor::ones(3, DType::F32, &Device::Cpu).unwrap();
        shared.set("encoder_optical.1.bias", &ones).unwrap();
        let b = conv.bias().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(b, vec![1.0; 3]);
    }

    #[test]
    fn clashes_and_foreign_names_are_errors_that_move_nothing() {
        let own = ParamStore::new(1);
        own.scope("encoder")
            .pp(1)
            .conv2d(1, 1, 1, 0, false)
            .unwrap();
        let shared = ParamStore::new(2);
        shared.adopt(&own, "encoder", "e").unwrap();
        let e = shared.adopt(&own, "encoder", "e").unwrap_err().to_string();
        assert!(e.contains("e.1.weight") && e.contains("exists"), "{e}");
        let e = shared.adopt(&own, "other", "x").unwrap_err().to_string();
        assert!(e.contains("outside `other`"), "{e}");
        assert!(shared.adopt(&shared, "e", "f").is_err());
        assert_eq!(shared.names().unwrap(), vec!["e.1.weight".to_string()]);
    }
}
