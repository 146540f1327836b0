use super::*;

#[test]
fn base64_matches_rfc4648_vectors() {
    for (i, o) in [
        ("", ""),
        ("f", "Zg=="),
        ("fo", "Zm8="),
        ("foo", "Zm9v"),
        ("foob", "Zm9vYg=="),
        ("fooba", "Zm9vYmE="),
        ("foobar", "Zm9vYmFy"),
    ] {
        assert_eq!(base64(i.as_bytes()), o);
    }
}

#[test]
fn a_circle_larger_than_the_box_is_cut_at_its_edges() {
    let bx = (0.0, 10.0, 0.0, 10.0);
    let pieces = clip_polyline(&ring((0.0, 0.0), 5.0, 360), bx);
    // Only the quarter in x, y >= 0 is inside; each piece stays within the box.
    let pts: Vec<_> = pieces.iter().flatten().collect();
    assert!(!pts.is_empty());
    for p in &pts {
        assert!(
            p.0 >= -1e-9 && p.0 <= 10.0 && p.1 >= -1e-9 && p.1 <= 10.0,
            "{p:?}"
        );
    }
    let inside = clip_polyline(&ring((5.0, 5.0), 2.0, 36), bx);
    assert_eq!(inside.len(), 1);
    assert_eq!(inside[0].len(), 37);
    assert!(clip_polyline(&ring((50.0, 50.0), 2.0, 36), bx).is_empty());
}

#[test]
fn runs_merge_across_short_gaps() {
    let mut ticks: Vec<Tick> = (0..100).map(|k| Tick::new(k * 50_000, true)).collect();
    for k in [10, 11, 12, 20, 21, 80] {
        ticks[k].safety = true;
    }
    let r = runs(&ticks, |t| t.safety);
    assert_eq!(r, vec![(500_000, 1_050_000, 5), (4_000_000, 4_000_000, 1)]);
}
