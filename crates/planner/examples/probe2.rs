use cinedrone_planner::chomp::{within_limits, Bounds};
use cinedrone_world::DVec3;
fn main() {
    let x: Vec<DVec3> = (1..=40).map(|_| DVec3::new(-30.0, 5.0, 3.8)).collect();
    let b = Bounds { lo: DVec3::splat(0.7), hi: DVec3::new(59.3, 39.3, 20.0) };
    let out = within_limits(DVec3::new(10.0, 30.0, 3.0), DVec3::new(-4.0, 2.0, 0.0), &x, 0.2, 5.0, 3.0, b);
    let mut p = DVec3::new(10.0, 30.0, 3.0); let mut v = DVec3::new(-4.0, 2.0, 0.0);
    for q in out { let nv = (q - p)/0.2; println!("{:.2?} v {:.2?} a {:.2}", q, nv, ((nv - v)/0.2).length()); p = q; v = nv; }
}
