//! ```sh
//! cargo run --release -p register-pair -- A.png B.png
//! ```
//! Without arguments it registers the shipped infrared/optical pair.

use std::path::PathBuf;

use register_pair::{register, shipped_pair};

fn main() -> anyhow::Result<()> {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    let (a, b) = match args.as_slice() {
        [a, b] => (a.clone(), b.clone()),
        [] => shipped_pair(),
        _ => anyhow::bail!("usage: register-pair [A B]"),
    };
    let reg = register(&a, &b)?;
    println!(
        "keypoints: {} / {}, matches: {}, inliers: {}",
        reg.first.len(),
        reg.second.len(),
        reg.matches.len(),
        reg.estimate.num_inliers()
    );
    match reg.homography() {
        Some(h) => println!("H (A -> B): {:?}", h.to_rows()),
        None => println!(
            "no homography: {}",
            reg.estimate.reason.as_deref().unwrap_or("unknown")
        ),
    }
    Ok(())
}
