//! A named subset of a pair dataset, and the seeded train/test split of one.

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use xpoint_core::{Error, Result};

use super::{ImagePair, PairDataset};

/// Some of another dataset's pairs, in the same sorted order.
#[derive(Debug)]
pub struct Subset<'a> {
    inner: &'a dyn PairDataset,
    names: Vec<String>,
}

impl<'a> Subset<'a> {
    /// The pairs of `inner` named in `names`; an unknown name is an error naming it.
    pub fn new(inner: &'a dyn PairDataset, mut names: Vec<String>) -> Result<Self> {
        names.sort();
        names.dedup();
        let all = inner.names();
        if let Some(missing) = names.iter().find(|n| all.binary_search(n).is_err()) {
            return Err(Error::invalid(
                "pair",
                missing,
                "is not in the dataset it was taken from",
            ));
        }
        Ok(Subset { inner, names })
    }
}

impl PairDataset for Subset<'_> {
    fn names(&self) -> &[String] {
        &self.names
    }

    fn modalities(&self) -> [String; 2] {
        self.inner.modalities()
    }

    fn load(&self, name: &str) -> Result<ImagePair> {
        if self
            .names
            .binary_search_by(|n| n.as_str().cmp(name))
            .is_err()
        {
            return Err(Error::invalid("pair", name, "is not in this subset"));
        }
        self.inner.load(name)
    }
}

/// Splits the names of `dataset` into `(train, test)` by a shuffle seeded with `seed`; the
/// test part is `round(fraction · n)` pairs, at least one of each part when `0 < fraction < 1`
/// and there are two pairs or more. Depends only on the sorted names and the seed.
pub fn split_names(
    dataset: &dyn PairDataset,
    fraction: f64,
    seed: u64,
) -> Result<(Vec<String>, Vec<String>)> {
    if !(fraction.is_finite() && (0.0..1.0).contains(&fraction)) {
        return Err(Error::invalid(
            "test_fraction",
            fraction,
            "must be in [0, 1)",
        ));
    }
    let mut all = dataset.names().to_vec();
    all.sort();
    let n = all.len();
    let mut n_test = (n as f64 * fraction).round() as usize;
    if fraction > 0.0 && n >= 2 {
        n_test = n_test.clamp(1, n - 1);
    }
    all.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let mut train = all.split_off(n_test);
    let mut test = all;
    train.sort();
    test.sort();
    Ok((train, test))
}

#[cfg(test)]
mod tests {
    use super::*;
    use xpoint_core::Image;

    #[derive(Debug)]
    struct Named(Vec<String>);

    impl PairDataset for Named {
        fn names(&self) -> &[String] {
            &self.0
        }
        fn modalities(&self) -> [String; 2] {
            ["a".into(), "b".into()]
        }
        fn load(&self, name: &str) -> Result<ImagePair> {
            let img = Image::new(2, 2, 1, vec![0.0; 4])?;
            Ok(ImagePair {
                name: name.into(),
                first: img.clone(),
                second: img,
            })
        }
    }

    fn dataset(n: usize) -> Named {
        Named((0..n).map(|i| format!("{i:03}.png")).collect())
    }

    #[test]
    fn split_is_disjoint_complete_and_seeded() {
        let d = dataset(20);
        let (train, test) = split_names(&d, 0.25, 7).unwrap();
        assert_eq!((train.len(), test.len()), (15, 5));
        let mut all: Vec<_> = train.iter().chain(&test).cloned().collect();
        all.sort();
        assert_eq!(all, d.0);
        assert_eq!(split_names(&d, 0.25, 7).unwrap(), (train.clone(), test));
        assert_ne!(split_names(&d, 0.25, 8).unwrap().0, train);
    }

    #[test]
    fn split_keeps_one_pair_on_each_side() {
        let (train, test) = split_names(&dataset(3), 0.01, 0).unwrap();
        assert_eq!((train.len(), test.len()), (2, 1));
        assert_eq!(split_names(&dataset(3), 0.0, 0).unwrap().1.len(), 0);
        assert!(split_names(&dataset(3), 1.0, 0).is_err());
        assert!(split_names(&dataset(3), f64::NAN, 0).is_err());
    }

    #[test]
    fn subset_loads_only_its_pairs() {
        let d = dataset(4);
        let s = Subset::new(&d, vec!["002.png".into(), "000.png".into()]).unwrap();
        assert_eq!(s.names(), ["000.png", "002.png"]);
        assert!(s.load("002.png").is_ok());
        let e = s.load("001.png").unwrap_err().to_string();
        assert!(e.contains("001.png"), "{e}");
        let e = Subset::new(&d, vec!["x.png".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.png"), "{e}");
    }
}
