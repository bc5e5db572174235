//! Robust homography estimation: RANSAC and MAGSAC++.
