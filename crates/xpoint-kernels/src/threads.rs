//! Process-wide threading settings for numeric workloads.

/// candle's variable for the size of its elementwise thread pool.
const CANDLE_THREADS: &str = "CANDLE_NUM_THREADS";

/// Keeps candle's elementwise kernels on the calling thread instead of candle's own thread
/// pool, unless `CANDLE_NUM_THREADS` is already set; returns whether this call set it.
///
/// Our heavy kernels run on rayon's workers, one per core. candle's pool adds threads of its
/// own for large elementwise ops (the gradient sums of a backward, mostly), which then spin
/// while waiting for work and share the cores with rayon's. On two cores, without that pool,
/// a SwinV2-T forward + backward took about 4 % less time, and the forwards were unchanged.
///
/// candle reads the variable once, when it first needs the pool, and setting a variable
/// while other threads may read the environment is unsound: call this at the top of `main`,
/// before any thread starts.
pub fn elementwise_ops_on_caller() -> bool {
    if std::env::var_os(CANDLE_THREADS).is_some() {
        return false;
    }
    std::env::set_var(CANDLE_THREADS, "1");
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The first call sets the variable unless it was set; no call overrides a value.
    #[test]
    fn sets_the_variable_once_and_keeps_a_given_value() {
        let before = std::env::var(CANDLE_THREADS).ok();
        let set = elementwise_ops_on_caller();
        assert_eq!(set, before.is_none());
        let now = std::env::var(CANDLE_THREADS).ok();
        assert_eq!(now, Some(before.unwrap_or_else(|| "1".to_string())));
        assert!(!elementwise_ops_on_caller());
        assert_eq!(std::env::var(CANDLE_THREADS).ok(), now);
    }
}
