//! RIFT2: radiation-variation insensitive feature transform (Li et al.).
