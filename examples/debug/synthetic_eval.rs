//! Quick look at the planner on a few synthetic scenes (the bench command does the full run).
fn main() -> anyhow::Result<()> {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(5);
    // Optional planner overrides as JSON, e.g. '{"approach_cone_deg": 20}'.
    let cfg: gasflow_grasp::PlannerConfig = match std::env::args().nth(2) {
        Some(j) => serde_json::from_str(&j)?,
        None => Default::default(),
    };
    let report = gasflow::bench::grasp::evaluation::evaluate_synthetic(
        n,
        0,
        &Default::default(),
        &cfg,
        &Default::default(),
        |_| {},
    )?;
    for t in report.tasks.iter().filter(|t| !t.top1_success) {
        println!(
            "{:>3} {:<20} grasps {:>2} t {:.3}s top1 {} top10 {:.1} ap {:.3} {:?} {:?}",
            t.scene,
            t.task,
            t.grasps,
            t.planning_time_s,
            t.top1_success,
            t.top10_precision,
            t.ap,
            t.error,
            t.top1_failure
        );
    }
    println!("{}", serde_json::to_string_pretty(&report.summary)?);
    Ok(())
}
