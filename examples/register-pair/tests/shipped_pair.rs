//! The example registers the shipped pair with the rotation the images really have.
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[test]
fn example_registers_the_shipped_pair() {
    let (a, b) = register_pair::shipped_pair();
    let reg = register_pair::register(&a, &b).unwrap();
    let r = reg.homography().expect("a homography").to_rows();
    // The infrared and optical images are about 180° apart.
    assert!(r[0][0] < -0.9 && r[1][1] < -0.9, "{r:?}");
    assert!(
        reg.estimate.num_inliers() >= 50,
        "{} inliers",
        reg.estimate.num_inliers()
    );
}
