//! Mutual nearest-neighbour matching.
