//! The sphere finder never panics and never returns non-finite numbers, whatever the scans
//! hold: NaN and infinite ranges, empty scans, single returns, duplicated angles, angles
//! outside [0, 360), odd rail positions.

use proptest::prelude::*;
use railcal::model::{RailToward, Scan, Stop};
use railcal::solver::sphere_find::{FindOptions, Roi, find_sphere};

fn odd_value() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => 1.0f64..9000.0,
        1 => Just(0.0),
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(-5.0),
        1 => Just(1e300),
        1 => Just(f64::MIN_POSITIVE),
    ]
}

fn scan() -> impl Strategy<Value = Scan> {
    (0usize..60, prop::bool::ANY).prop_flat_map(|(n, sorted)| {
        (
            prop::collection::vec(
                prop_oneof![8 => -720.0f64..720.0, 1 => Just(f64::NAN), 1 => Just(0.0)],
                n,
            ),
            prop::collection::vec(odd_value(), n),
        )
            .prop_map(move |(mut angle_deg, range_mm)| {
                if sorted {
                    angle_deg.sort_by(f64::total_cmp);
                }
                Scan {
                    angle_deg,
                    range_mm,
                    intensity: None,
                    t_s: None,
                }
            })
    })
}

fn stops() -> impl Strategy<Value = Vec<Stop>> {
    prop::collection::vec(
        (
            prop_oneof![8 => -500.0f64..500.0, 1 => Just(0.0)],
            prop::collection::vec(scan(), 0..3),
        )
            .prop_map(|(rail_mm, scans)| Stop { rail_mm, scans }),
        0..8,
    )
}

/// A real arc of a 100 mm ball seen at every stop, plus garbage, so the finder gets past
/// candidate selection into consensus and re-selection.
fn with_ball(mut stops: Vec<Stop>, noise: Vec<f64>) -> Vec<Stop> {
    for (k, stop) in stops.iter_mut().enumerate() {
        // v = (0, 0.1, -√0.99): the centre moves 2 mm in y and 19.9 mm in h per stop.
        let h = -60.0 + 20.0 * 0.99f64.sqrt() * k as f64;
        let rho = (100.0f64 * 100.0 - h * h).max(0.0).sqrt();
        let (cx, cy) = (0.0, 600.0 - 2.0 * k as f64);
        let mut angle_deg = Vec::new();
        let mut range_mm = Vec::new();
        for i in 0..500 {
            let a = (i as f64 * 0.72).to_radians();
            let (s, c) = a.sin_cos();
            let t = cx * c + cy * s;
            let b2 = cx * cx + cy * cy - t * t;
            let r = if t > 0.0 && b2 < rho * rho {
                t - (rho * rho - b2).sqrt()
            } else {
                1500.0
            };
            angle_deg.push(i as f64 * 0.72);
            range_mm.push(r + noise.get(i % noise.len().max(1)).copied().unwrap_or(0.0));
        }
        stop.rail_mm = 20.0 * k as f64;
        stop.scans.push(Scan {
            angle_deg,
            range_mm,
            intensity: None,
            t_s: None,
        });
    }
    stops
}

fn check(stops: &[Stop], radius: f64, opts: &FindOptions) {
    match find_sphere(stops, radius, RailToward::PlusZ, opts) {
        Ok(det) => {
            assert_eq!(det.stops.len(), stops.len());
            for s in &det.stops {
                assert_eq!(s.points_mm.len(), s.returns.len());
                assert!(
                    s.points_mm
                        .iter()
                        .all(|p| p.x.is_finite() && p.y.is_finite())
                );
                assert!(s.travel_mm.is_finite());
                if let Some(c) = s.circle {
                    assert!(c.circle.radius_mm.is_finite() && c.rms_mm.is_finite());
                }
                for &(scan, i) in &s.returns {
                    let r = stops[s.stop_index].scans[scan].range_mm[i];
                    assert!(r.is_finite() && r > 0.0, "an invalid return was selected");
                }
            }
            if let Some((v, c)) = det.preliminary {
                assert!(v.iter().chain(c.coords.iter()).all(|x| x.is_finite()));
            }
        }
        Err(e) => assert!(!e.to_string().is_empty()),
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn garbage_never_panics(stops in stops(), radius in prop_oneof![Just(114.0), 1.0f64..500.0, Just(f64::NAN), Just(-1.0)]) {
        check(&stops, radius, &FindOptions::default());
    }

    #[test]
    fn a_ball_among_garbage_never_panics(
        stops in stops(),
        noise in prop::collection::vec(prop_oneof![8 => -1.0f64..1.0, 1 => Just(f64::NAN), 1 => Just(-2000.0)], 1..50),
        a0 in -360.0f64..360.0,
        span in 1.0f64..359.0,
    ) {
        let stops = with_ball(stops, noise);
        check(&stops, 100.0, &FindOptions::default());
        let roi = Roi {
            angle_min_deg: a0,
            angle_max_deg: (a0 + span).min(360.0),
            range_min_mm: 0.0,
            range_max_mm: 5000.0,
        };
        if roi.validate().is_ok() {
            check(&stops, 100.0, &FindOptions { roi: Some(roi), ..FindOptions::default() });
        }
    }
}

#[test]
fn a_clean_ball_is_found_by_the_property_generator() {
    // Guard against a vacuous property: the generated ball is findable.
    let stops = with_ball(vec![Stop::default(); 7], vec![0.0]);
    let det =
        find_sphere(&stops, 100.0, RailToward::PlusZ, &FindOptions::default()).expect("found");
    assert!(det.stops_found() >= 5, "{}", det.stops_found());
}
