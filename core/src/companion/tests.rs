use super::*;

#[test]
fn the_counters_are_logged_under_the_schema_names() {
    let names: Vec<&str> = Counters::default().named().iter().map(|c| c.0).collect();
    assert_eq!(names, tlog::COUNTERS);
}

#[test]
fn a_position_makes_its_tick_due_a_hair_early_and_the_watchdog_waits_for_it() {
    // Given ticks every 20 ms and positions at exactly 50 Hz, on whole microseconds.
    let dt = 1.0 / 50.0;
    let mut next = 0.0;
    let mut ticks = 0;
    for k in 0..5_000u32 {
        let now = f64::from(k) * 0.02;
        let now = (now * 1e6).round() / 1e6;
        // When each position arrives, its tick is due, even where the running sum of
        // the schedule has drifted above the position's time.
        assert!(
            tick_due(now, next, dt, true),
            "position {k} at {now} s, tick at {next} s"
        );
        // And the watchdog, a few ms before or after, leaves it to the position.
        assert!(!tick_due(now - 0.004, next, dt, false));
        assert!(!tick_due(now + 0.004, next, dt, false));
        next = (next + dt).max(now);
        ticks += 1;
    }
    assert_eq!(ticks, 5_000);
    // And a position half a period early is not: no extra ticks, the rate holds.
    assert!(!tick_due(0.01, 0.02, dt, true));
    // And without positions the watchdog ticks half a period late.
    assert!(!tick_due(0.029, 0.02, dt, false));
    assert!(tick_due(0.03, 0.02, dt, false));
}
