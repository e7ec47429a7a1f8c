//! Unit tests of `people::track`.

use super::*;

#[test]
fn tracklets_of_one_person_lost_for_a_while_are_joined_and_others_are_not() {
    let e = |id, first, last, a: (f64, f64), b: (f64, f64)| Ends {
        id,
        first,
        last,
        first_at: (DVec2::new(a.0, a.1), 300.0),
        last_at: (DVec2::new(b.0, b.1), 300.0),
        first_look: Look::whole([0.5; 3], [0.5; 3]),
        last_look: Look::whole([0.5; 3], [0.5; 3]),
    };
    let ends = [
        e(0, 0, 100, (50.0, 200.0), (340.0, 150.0)),
        e(1, 0, 300, (260.0, 180.0), (330.0, 230.0)),
        e(2, 120, 170, (300.0, 190.0), (290.0, 210.0)), // 0 lost for 20 frames, 55 px on
        e(3, 180, 260, (320.0, 240.0), (270.0, 200.0)), // then 2 for 10
        e(4, 200, 210, (900.0, 200.0), (905.0, 200.0)), // someone else, far away
        e(5, 400, 420, (275.0, 205.0), (280.0, 205.0)), // too long after anyone
    ];
    let m = stitch(&ends, 45);
    assert_eq!(m.into_iter().collect::<Vec<_>>(), vec![(2, 0), (3, 0)]);
    // Someone in other trousers where person 0 was lost is not person 0 (but may still be
    // continued by tracklet 3, whose look at its start is that tracklet's at its end).
    let mut other = ends;
    other[2].first_look = Look::whole([0.5; 3], [0.2, 0.2, 0.6]);
    assert_eq!(
        stitch(&other, 45).into_iter().collect::<Vec<_>>(),
        vec![(3, 2)]
    );
}

fn person(x: f64, y: f64, look: f64) -> Observation {
    let keypoints = (0..10)
        .map(|k| (DVec2::new(x + 3.0 * k as f64, y + 10.0 * k as f64), 0.9))
        .collect();
    Observation {
        min: DVec2::new(x - 20.0, y - 10.0),
        max: DVec2::new(x + 50.0, y + 110.0),
        keypoints,
        score: 0.8,
        look: Some(Look::whole([look; 3], [look; 3])),
    }
}

#[test]
fn two_people_crossing_keep_their_ids_through_an_occlusion() {
    let mut t = Tracker::new(TrackerParams::default());
    let mut seen: Vec<Vec<Option<u32>>> = Vec::new();
    for f in 0..40 {
        let (a, b) = (
            person(50.0 + 4.0 * f as f64, 100.0, 0.3),
            person(300.0 - 4.0 * f as f64, 100.0, 0.6),
        );
        // Person b is hidden for frames 18–25 (behind a), and the detector lists them in
        // either order.
        let obs = if (18..26).contains(&f) {
            vec![a.clone()]
        } else if f % 2 == 0 {
            vec![a.clone(), b.clone()]
        } else {
            vec![b.clone(), a.clone()]
        };
        let ids = t.update(&obs);
        let (ia, ib) = if (18..26).contains(&f) {
            (ids[0], None)
        } else if f % 2 == 0 {
            (ids[0], ids[1])
        } else {
            (ids[1], ids[0])
        };
        seen.push(vec![ia, ib]);
    }
    assert!(seen.iter().all(|s| s[0] == Some(0)), "{seen:?}");
    assert!(
        seen.iter()
            .filter(|s| s[1].is_some())
            .all(|s| s[1] == Some(1)),
        "{seen:?}"
    );
    // Someone new far away gets a new id.
    assert_eq!(
        t.update(&[person(50.0 + 160.0, 100.0, 0.3), person(900.0, 400.0, 0.5)]),
        vec![Some(0), Some(2)]
    );
    assert_eq!(
        t.confirmed().iter().copied().collect::<Vec<_>>(),
        vec![0, 1]
    );
}

#[test]
fn low_scores_only_continue_tracks_and_one_frame_ghosts_are_never_confirmed() {
    let mut t = Tracker::new(TrackerParams::default());
    for f in 0..10 {
        let mut a = person(100.0 + 2.0 * f as f64, 100.0, 0.3);
        // Half hidden from frame 5 on: the detector is less sure, the person is still there.
        if f >= 5 {
            a.score = 0.25;
        }
        let mut obs = vec![a];
        // A low-score detection of nobody we know, and a confident one-frame ghost.
        let mut stray = person(600.0, 300.0, 0.9);
        stray.score = 0.2;
        obs.push(stray);
        if f == 3 {
            obs.push(person(400.0, 50.0, 0.1));
        }
        let ids = t.update(&obs);
        assert_eq!(ids[0], Some(0), "frame {f}");
        assert_eq!(ids[1], None, "frame {f}");
    }
    assert_eq!(t.confirmed().iter().copied().collect::<Vec<_>>(), vec![0]);
}

/// A tracker that saw one person walk right for 10 frames (look 0.3, at x = 118 last), then
/// missed them for `missed` frames.
fn walker_missed(missed: usize) -> Tracker {
    let mut t = Tracker::new(TrackerParams::default());
    for f in 0..10 {
        t.update(&[person(100.0 + 2.0 * f as f64, 100.0, 0.3)]);
    }
    for _ in 0..missed {
        t.update(&[]);
    }
    t
}

#[test]
fn a_person_missed_for_a_frame_is_continued_though_their_look_changed() {
    // One frame without a detection, then the same person where they should be, their look
    // shifted by the pose (farther than a re-identification after a long loss accepts).
    let mut t = walker_missed(1);
    let back = person(122.0, 100.0, 0.3 + 1.5 * MAX_REID_LOOK);
    assert_eq!(t.update(&[back]), vec![Some(0)]);
    // After a long loss the same change is someone else.
    let mut t = walker_missed(BRIEF_LOSS_FRAMES + 1);
    let back = person(120.0, 100.0, 0.3 + 1.5 * MAX_REID_LOOK);
    assert_eq!(t.update(&[back]), vec![Some(1)]);
}

#[test]
fn someone_in_another_pose_where_a_missed_person_was_must_look_like_them() {
    // a is missed for a frame; where they should be, the detector finds someone half hidden
    // behind them: as large, a little differently coloured, their keypoints in another pose.
    let mut t = walker_missed(1);
    let mut other = person(122.0, 100.0, 0.3 + 1.5 * MAX_REID_LOOK);
    for (k, (p, _)) in other.keypoints.iter_mut().enumerate() {
        *p = DVec2::new(122.0 + 40.0 - 6.0 * k as f64, 100.0 + 5.0 * k as f64);
    }
    assert_eq!(t.update(&[other]), vec![Some(1)]);
}

#[test]
fn a_person_lost_for_two_seconds_is_recognised_and_a_stranger_is_not() {
    for (look, expected) in [(0.3, Some(0)), (0.7, Some(1))] {
        let mut t = Tracker::new(TrackerParams::default());
        for f in 0..20 {
            t.update(&[person(100.0 + 2.0 * f as f64, 100.0, 0.3)]);
        }
        // 60 frames behind a wall, then back a little farther on than where they were lost.
        for _ in 0..60 {
            t.update(&[]);
        }
        let ids = t.update(&[person(170.0, 100.0, look)]);
        assert_eq!(ids, vec![expected], "look {look}");
    }
}

#[test]
fn the_kalman_filter_learns_a_constant_velocity() {
    let mut a = Axis::new(0.0, 10.0, 5.0);
    for f in 1..30 {
        a.predict(1.0, 0.1);
        a.update(3.0 * f as f64, 1.0);
    }
    assert!((a.v - 3.0).abs() < 0.05, "{}", a.v);
    assert!((a.x - 87.0).abs() < 0.5, "{}", a.x);
    // Uncertainty grows while nothing is seen.
    let before = a.p[0][0];
    a.predict(1.0, 0.1);
    assert!(a.p[0][0] > before);
}

/// `p` with only `keep` of its box's height seen, from the top (`from_top`: a person hidden from
/// the waist down, or cut by the frame's bottom edge) or from the bottom (seen below the waist
/// only); the look's other half is not shown.
fn cut(p: &Observation, keep: f64, from_top: bool) -> Observation {
    let mut o = p.clone();
    let h = keep * (p.max.y - p.min.y);
    if from_top {
        o.max.y = o.min.y + h;
        o.look = o.look.map(|l| Look { lower: None, ..l });
    } else {
        o.min.y = o.max.y - h;
        o.look = o.look.map(|l| Look { upper: None, ..l });
    }
    o
}

#[test]
fn a_person_hidden_in_part_and_seen_whole_again_keeps_their_id() {
    let mut t = Tracker::new(TrackerParams::default());
    // Walking right; in frames 15–29 only the head and shoulders show, in frames 40–54 only the
    // legs: the box's centre jumps by a third of the person's height and back, its height by
    // 3.3×.
    let mut ids = Vec::new();
    for f in 0..65 {
        let a = person(100.0 + 2.0 * f as f64, 100.0, 0.3);
        let a = match f {
            15..30 => cut(&a, 0.3, true),
            40..55 => cut(&a, 0.3, false),
            _ => a,
        };
        ids.push(t.update(&[a])[0]);
    }
    assert!(ids.iter().all(|i| *i == Some(0)), "{ids:?}");
    // The look kept both halves, each from the frames that showed it.
    let track = &t.tracks[0];
    assert!(
        track
            .look
            .is_some_and(|l| l.lower.is_some() && l.upper.is_some())
    );
}

#[test]
fn looks_are_compared_on_the_halves_both_show() {
    let whole = Look::whole([0.3; 3], [0.3; 3]);
    let chest = Look {
        upper: Some([0.32; 3]),
        lower: None,
    };
    assert!((whole.distance(&chest).unwrap_or(1.0) - 0.02).abs() < 1e-12);
    let legs = Look {
        upper: None,
        lower: Some([0.3; 3]),
    };
    assert_eq!(chest.distance(&legs), None);
    assert!(!chest.distance(&legs).is_some_and(|d| d <= 1.0));
    // The mean and the learnt look keep a half where any look shows it.
    let mean = mean_look(&[chest, legs]);
    assert_eq!(mean.upper, Some([0.32; 3]));
    assert_eq!(mean.lower, Some([0.3; 3]));
    assert_eq!(chest.blend(&legs, 0.1), mean);
    let blended = whole.blend(&chest, 0.5);
    assert!((blended.upper.unwrap_or([0.0; 3])[0] - 0.31).abs() < 1e-12);
    assert_eq!(blended.lower, Some([0.3; 3]));
}

#[test]
fn tracklets_whose_looks_share_no_half_are_not_joined() {
    let e = |id, first, last, look: Look| Ends {
        id,
        first,
        last,
        first_at: (DVec2::new(100.0, 100.0), 300.0),
        last_at: (DVec2::new(100.0, 100.0), 300.0),
        first_look: look,
        last_look: look,
    };
    let chest = Look {
        upper: Some([0.3; 3]),
        lower: None,
    };
    let legs = Look {
        upper: None,
        lower: Some([0.3; 3]),
    };
    assert!(stitch(&[e(0, 0, 10, chest), e(1, 20, 30, legs)], 45).is_empty());
    assert_eq!(
        stitch(&[e(0, 0, 10, chest), e(1, 20, 30, chest)], 45).len(),
        1
    );
}
