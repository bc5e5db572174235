//! A bounded pool of reusable work buffers, shared by threads: large scratch allocations are
//! taken from it and given back, so that repeated runs on one size neither allocate nor touch
//! fresh (page-faulting, kernel-zeroed) memory.

use std::sync::Mutex;

/// Keeps at most `keep` items given back; `take` hands out one of them or a default one.
/// Items come back with whatever contents they had.
pub struct Pool<T> {
    items: Mutex<Vec<T>>,
    keep: usize,
}

impl<T: Default> Pool<T> {
    /// An empty pool that keeps at most `keep` items.
    pub const fn new(keep: usize) -> Self {
        Pool {
            items: Mutex::new(Vec::new()),
            keep,
        }
    }

    /// An item from the pool, or `T::default()` when it is empty.
    pub fn take(&self) -> T {
        self.items
            .lock()
            .ok()
            .and_then(|mut p| p.pop())
            .unwrap_or_default()
    }

    /// Returns an item; it is dropped when the pool already keeps `keep`.
    pub fn give(&self, item: T) {
        if let Ok(mut p) = self.items.lock() {
            if p.len() < self.keep {
                p.push(item);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reuses_what_was_given_and_keeps_a_bounded_number() {
        let pool: Pool<Vec<u8>> = Pool::new(1);
        assert!(pool.take().is_empty());
        pool.give(vec![1, 2]);
        pool.give(vec![3]);
        assert_eq!(pool.take(), vec![1, 2]);
        assert!(pool.take().is_empty());
    }
}
