//! SURF: speeded-up robust features (Bay et al., CVIU 2008).
