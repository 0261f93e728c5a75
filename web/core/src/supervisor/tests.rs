use super::*;

const SEC: i64 = 1000;
const MIN: i64 = 60 * SEC;

fn t(ms: i64) -> Time {
    Time::from_millis(ms)
}

fn sup() -> Supervisor {
    Supervisor::new(Config::default(), t(0)).unwrap()
}

fn drain(s: &mut Supervisor) -> Vec<Event> {
    std::iter::from_fn(|| s.poll_event()).collect()
}

fn kinds(s: &mut Supervisor) -> Vec<(String, EventKind)> {
    drain(s).into_iter().map(|e| (e.user, e.kind)).collect()
}

fn holder(s: &Supervisor) -> Option<ClientId> {
    s.holder().map(|h| h.client)
}

fn granted(reason: GrantReason, deadline: i64) -> EventKind {
    EventKind::Granted {
        reason,
        deadline: t(deadline),
    }
}

fn released(reason: ReleaseReason) -> EventKind {
    EventKind::Released { reason }
}

#[test]
fn the_default_configuration_is_valid_and_bad_values_name_their_key() {
    assert_eq!(Config::default().validate(), Ok(()));
    let bad = Config {
        warnings_ms: vec![40 * MIN],
        ..Config::default()
    };
    let err = bad.validate().unwrap_err();
    assert_eq!(err.key, "warnings_ms");
    assert!(err.to_string().contains("2400000"), "{err}");
    let bad = Config {
        client_quota: 0,
        ..Config::default()
    };
    assert_eq!(bad.validate().unwrap_err().key, "client_quota");
    assert!(
        Supervisor::new(
            Config {
                keep_alive_ms: 0,
                ..Config::default()
            },
            t(0)
        )
        .is_err()
    );
}

#[test]
fn a_guest_watches_but_may_not_request_the_token_and_the_refusal_is_audited() {
    let mut s = sup();
    let g = s.handle_connect(t(0), "gus", Level::Guest).unwrap();
    drain(&mut s);
    let refusal = s.handle_request(t(1), g).unwrap_err();
    assert_eq!(
        refusal,
        Refusal::Level {
            needed: Level::Operator,
            have: Level::Guest
        }
    );
    assert_eq!(holder(&s), None);
    assert_eq!(
        kinds(&mut s),
        vec![(
            "gus".into(),
            EventKind::Refused {
                request: "request",
                refusal
            }
        )]
    );
}

#[test]
fn first_come_first_served_the_free_token_is_granted_and_later_requests_queue_in_order() {
    let mut s = sup();
    let a = s.handle_connect(t(0), "ann", Level::Operator).unwrap();
    let b = s.handle_connect(t(0), "bob", Level::Operator).unwrap();
    let c = s.handle_connect(t(0), "cat", Level::Operator).unwrap();
    drain(&mut s);
    assert_eq!(s.handle_request(t(10), a), Ok(Grant::Granted));
    assert_eq!(
        s.handle_request(t(20), c),
        Ok(Grant::Queued { position: 1 })
    );
    assert_eq!(
        s.handle_request(t(30), b),
        Ok(Grant::Queued { position: 2 })
    );
    assert_eq!(s.handle_request(t(40), a), Ok(Grant::Held));
    assert_eq!(
        s.handle_request(t(50), c),
        Ok(Grant::Queued { position: 1 }),
        "asking again keeps the place"
    );
    assert_eq!(s.position(b), Some(2));
    assert_eq!(s.position(a), None);
    assert_eq!(
        kinds(&mut s),
        vec![
            ("ann".into(), granted(GrantReason::Free, 10 + 30 * MIN)),
            ("cat".into(), EventKind::Queued { position: 1 }),
            ("bob".into(), EventKind::Queued { position: 2 }),
        ]
    );
}

#[test]
fn the_highest_level_present_goes_first_then_the_longest_waiting() {
    let mut s = sup();
    let holder_op = s.handle_connect(t(0), "ann", Level::Operator).unwrap();
    let early_op = s.handle_connect(t(0), "bob", Level::Operator).unwrap();
    let late_admin = s.handle_connect(t(0), "root", Level::Admin).unwrap();
    s.handle_request(t(1), holder_op).unwrap();
    s.handle_request(t(2), early_op).unwrap();
    assert_eq!(
        s.handle_request(t(3), late_admin),
        Ok(Grant::Queued { position: 1 })
    );
    assert_eq!(s.position(early_op), Some(2));
    s.handle_release(t(4), holder_op).unwrap();
    assert_eq!(holder(&s), Some(late_admin));
    s.handle_release(t(5), late_admin).unwrap();
    assert_eq!(holder(&s), Some(early_op));
}

#[test]
fn on_release_the_longest_waiting_user_is_promoted() {
    let mut s = sup();
    let a = s.handle_connect(t(0), "ann", Level::Operator).unwrap();
    let b = s.handle_connect(t(0), "bob", Level::Operator).unwrap();
    let c = s.handle_connect(t(0), "cat", Level::Operator).unwrap();
    s.handle_request(t(1), a).unwrap();
    s.handle_request(t(2), b).unwrap();
    s.handle_request(t(3), c).unwrap();
    drain(&mut s);
    s.handle_release(t(4), a).unwrap();
    assert_eq!(
        kinds(&mut s),
        vec![
            ("ann".into(), released(ReleaseReason::Explicit)),
            ("bob".into(), granted(GrantReason::Promoted, 4 + 30 * MIN)),
        ]
    );
    assert_eq!(s.position(c), Some(1));
}

#[test]
fn on_logout_the_token_passes_on_and_the_client_is_gone() {
    let mut s = sup();
    let a = s.handle_connect(t(0), "ann", Level::Operator).unwrap();
    let b = s.handle_connect(t(0), "bob", Level::Operator).unwrap();
    s.handle_request(t(1), a).unwrap();
    s.handle_request(t(2), b).unwrap();
    drain(&mut s);
    s.handle_disconnect(t(3), a).unwrap();
    assert_eq!(
        kinds(&mut s),
        vec![
            ("ann".into(), released(ReleaseReason::Logout)),
            (
                "ann".into(),
                EventKind::Disconnected {
                    reason: DisconnectReason::Logout
                }
            ),
            ("bob".into(), granted(GrantReason::Promoted, 3 + 30 * MIN)),
        ]
    );
    assert_eq!(s.handle_request(t(4), a), Err(Refusal::UnknownClient));
    assert_eq!(s.handle_disconnect(t(4), a), Err(Refusal::UnknownClient));
}

#[test]
fn a_client_silent_for_the_keep_alive_and_the_grace_is_dropped_and_loses_the_token() {
    let mut s = sup();
    let a = s.handle_connect(t(0), "ann", Level::Operator).unwrap();
    let b = s.handle_connect(t(0), "bob", Level::Operator).unwrap();
    s.handle_request(t(0), a).unwrap();
    s.handle_request(t(0), b).unwrap();
    // Bob keeps alive; Ann's last sign of life is at 0.
    s.handle_keep_alive(t(50 * SEC), b).unwrap();
    assert_eq!(
        s.poll_timeout(),
        Some(t(75 * SEC)),
        "60 s keep-alive + 15 s grace"
    );
    s.handle_timeout(t(75 * SEC - 1));
    assert_eq!(holder(&s), Some(a), "still inside the grace period");
    drain(&mut s);
    s.handle_timeout(t(80 * SEC));
    let events = drain(&mut s);
    assert!(events.iter().all(|e| e.at == t(75 * SEC)), "{events:?}");
    let events: Vec<_> = events.into_iter().map(|e| (e.user, e.kind)).collect();
    assert_eq!(
        events,
        vec![
            ("ann".into(), released(ReleaseReason::TimedOut)),
            (
                "ann".into(),
                EventKind::Disconnected {
                    reason: DisconnectReason::TimedOut
                }
            ),
            (
                "bob".into(),
                granted(GrantReason::Promoted, 75 * SEC + 30 * MIN)
            ),
        ]
    );
    assert_eq!(
        s.handle_keep_alive(t(81 * SEC), a),
        Err(Refusal::UnknownClient)
    );
    // Any request is a keep-alive: Bob's token request at 0 and keep-alive at 50 s keep him
    // to 125 s.
    s.handle_timeout(t(125 * SEC - 1));
    assert!(s.client(b).is_some());
    s.handle_timeout(t(125 * SEC));
    assert!(s.client(b).is_none());
    assert_eq!(holder(&s), None);
}

#[test]
fn the_client_quota_refuses_one_more_until_one_leaves() {
    let mut s = Supervisor::new(
        Config {
            client_quota: 2,
            ..Config::default()
        },
        t(0),
    )
    .unwrap();
    let a = s.handle_connect(t(0), "ann", Level::Admin).unwrap();
    s.handle_connect(t(0), "bob", Level::Guest).unwrap();
    drain(&mut s);
    assert_eq!(
        s.handle_connect(t(1), "cat", Level::Admin),
        Err(Refusal::QuotaFull { quota: 2 })
    );
    assert_eq!(
        kinds(&mut s),
        vec![(
            "cat".into(),
            EventKind::ConnectRefused {
                refusal: Refusal::QuotaFull { quota: 2 }
            }
        )]
    );
    s.handle_disconnect(t(2), a).unwrap();
    assert!(s.handle_connect(t(3), "cat", Level::Admin).is_ok());
}

#[test]
fn the_holder_is_warned_at_5_and_1_minutes_and_loses_the_token_at_the_limit() {
    let mut s = sup();
    let a = s.handle_connect(t(0), "ann", Level::Operator).unwrap();
    let b = s.handle_connect(t(0), "bob", Level::Operator).unwrap();
    s.handle_request(t(0), a).unwrap();
    s.handle_request(t(0), b).unwrap();
    drain(&mut s);
    // Keep both alive every 30 s and collect what happens.
    let mut events = Vec::new();
    let mut now = 0;
    while now < 31 * MIN {
        now += 30 * SEC;
        s.handle_keep_alive(t(now), a).ok();
        s.handle_keep_alive(t(now), b).ok();
        events.extend(drain(&mut s));
    }
    let got: Vec<(i64, String, EventKind)> = events
        .into_iter()
        .map(|e| (e.at.millis(), e.user, e.kind))
        .collect();
    assert_eq!(
        got,
        vec![
            (
                25 * MIN,
                "ann".into(),
                EventKind::Warning {
                    remaining_ms: 5 * MIN,
                    then: ReleaseReason::HoldLimit
                }
            ),
            (
                29 * MIN,
                "ann".into(),
                EventKind::Warning {
                    remaining_ms: MIN,
                    then: ReleaseReason::HoldLimit
                }
            ),
            (30 * MIN, "ann".into(), released(ReleaseReason::HoldLimit)),
            (
                30 * MIN,
                "bob".into(),
                granted(GrantReason::Promoted, 60 * MIN)
            ),
        ]
    );
}

#[test]
fn poll_timeout_names_the_next_deadline() {
    let mut s = sup();
    assert_eq!(s.poll_timeout(), None);
    let a = s.handle_connect(t(0), "ann", Level::Operator).unwrap();
    assert_eq!(s.poll_timeout(), Some(t(75 * SEC)));
    s.handle_request(t(0), a).unwrap();
    let mut now = 0;
    while now < 25 * MIN - 30 * SEC {
        now += 30 * SEC;
        s.handle_keep_alive(t(now), a).unwrap();
    }
    assert_eq!(
        s.poll_timeout(),
        Some(t(25 * MIN)),
        "the 5-minute warning comes first"
    );
}

#[test]
fn the_holder_may_extend_only_while_nobody_waits() {
    let mut s = sup();
    let a = s.handle_connect(t(0), "ann", Level::Operator).unwrap();
    let b = s.handle_connect(t(0), "bob", Level::Operator).unwrap();
    s.handle_request(t(0), a).unwrap();
    assert_eq!(
        s.handle_extend(t(1), b),
        Err(Refusal::NoToken),
        "only the holder extends"
    );
    assert_eq!(s.handle_extend(t(10 * SEC), a), Ok(t(10 * SEC + 30 * MIN)));
    assert_eq!(s.holder().unwrap().deadline, t(10 * SEC + 30 * MIN));
    s.handle_request(t(20 * SEC), b).unwrap();
    drain(&mut s);
    assert_eq!(s.handle_extend(t(30 * SEC), a), Err(Refusal::SomeoneWaits));
    assert_eq!(s.holder().unwrap().deadline, t(10 * SEC + 30 * MIN));
    assert_eq!(
        kinds(&mut s),
        vec![(
            "ann".into(),
            EventKind::Refused {
                request: "extend",
                refusal: Refusal::SomeoneWaits
            }
        )]
    );
    // Bob leaves the queue: Ann may extend again.
    s.handle_release(t(40 * SEC), b).unwrap();
    assert_eq!(s.handle_extend(t(50 * SEC), a), Ok(t(50 * SEC + 30 * MIN)));
}

#[test]
fn an_extension_resets_the_warnings() {
    let mut s = sup();
    let a = s.handle_connect(t(0), "ann", Level::Operator).unwrap();
    s.handle_request(t(0), a).unwrap();
    let mut now = 0;
    while now < 26 * MIN {
        now += 30 * SEC;
        s.handle_keep_alive(t(now), a).unwrap();
    }
    drain(&mut s);
    s.handle_extend(t(now), a).unwrap();
    while now < now + 1 && now < 26 * MIN + 26 * MIN {
        now += 30 * SEC;
        s.handle_keep_alive(t(now), a).unwrap();
    }
    let warnings: Vec<i64> = drain(&mut s)
        .into_iter()
        .filter(|e| matches!(e.kind, EventKind::Warning { .. }))
        .map(|e| e.at.millis())
        .collect();
    assert_eq!(warnings, vec![26 * MIN + 25 * MIN]);
}

#[test]
fn a_queued_client_may_withdraw_and_a_stranger_cannot_release() {
    let mut s = sup();
    let a = s.handle_connect(t(0), "ann", Level::Operator).unwrap();
    let b = s.handle_connect(t(0), "bob", Level::Operator).unwrap();
    let c = s.handle_connect(t(0), "cat", Level::Operator).unwrap();
    s.handle_request(t(0), a).unwrap();
    s.handle_request(t(0), b).unwrap();
    drain(&mut s);
    s.handle_release(t(1), b).unwrap();
    assert_eq!(s.position(b), None);
    assert_eq!(s.handle_release(t(2), c), Err(Refusal::NotHoldingOrQueued));
    assert_eq!(holder(&s), Some(a));
    assert_eq!(
        kinds(&mut s),
        vec![
            ("bob".into(), EventKind::Withdrawn),
            (
                "cat".into(),
                EventKind::Refused {
                    request: "release",
                    refusal: Refusal::NotHoldingOrQueued
                }
            ),
        ]
    );
    // The holder releases with nobody waiting: the token is free.
    s.handle_release(t(3), a).unwrap();
    assert_eq!(holder(&s), None);
}

#[test]
fn an_administrator_pre_empts_and_an_operator_cannot() {
    let mut s = sup();
    let a = s.handle_connect(t(0), "ann", Level::Operator).unwrap();
    let b = s.handle_connect(t(0), "bob", Level::Operator).unwrap();
    let root = s.handle_connect(t(0), "root", Level::Admin).unwrap();
    s.handle_request(t(0), a).unwrap();
    s.handle_request(t(0), b).unwrap();
    drain(&mut s);
    assert_eq!(
        s.handle_preempt(t(1), b),
        Err(Refusal::Level {
            needed: Level::Admin,
            have: Level::Operator
        })
    );
    assert_eq!(s.handle_preempt(t(2), root), Ok(Grant::Granted));
    assert_eq!(s.handle_preempt(t(3), root), Ok(Grant::Held));
    assert_eq!(
        kinds(&mut s),
        vec![
            (
                "bob".into(),
                EventKind::Refused {
                    request: "preempt",
                    refusal: Refusal::Level {
                        needed: Level::Admin,
                        have: Level::Operator
                    }
                }
            ),
            ("ann".into(), released(ReleaseReason::Preempted)),
            (
                "root".into(),
                granted(GrantReason::Preemption, 2 + 30 * MIN)
            ),
        ]
    );
    // Bob is still queued; Ann, pre-empted, is not.
    assert_eq!(s.position(b), Some(1));
    assert_eq!(s.position(a), None);
    s.handle_release(t(4), root).unwrap();
    assert_eq!(holder(&s), Some(b));
}

#[test]
fn bookings_that_overlap_are_empty_start_in_the_past_or_are_too_long_are_refused() {
    let mut s = sup();
    s.handle_timeout(t(10 * MIN));
    let id = s
        .handle_book(
            t(10 * MIN),
            "ann",
            Level::Operator,
            t(20 * MIN),
            t(30 * MIN),
        )
        .unwrap();
    let book = |s: &mut Supervisor, user: &str, level, from: i64, to: i64| {
        s.handle_book(t(10 * MIN), user, level, t(from * MIN), t(to * MIN))
    };
    assert_eq!(
        book(&mut s, "bob", Level::Operator, 25, 35),
        Err(Refusal::Overlap { id })
    );
    assert_eq!(
        book(&mut s, "bob", Level::Operator, 15, 21),
        Err(Refusal::Overlap { id })
    );
    assert_eq!(
        book(&mut s, "bob", Level::Operator, 21, 22),
        Err(Refusal::Overlap { id })
    );
    assert_eq!(
        book(&mut s, "ann", Level::Operator, 15, 40),
        Err(Refusal::Overlap { id })
    );
    assert_eq!(
        book(&mut s, "bob", Level::Operator, 40, 40),
        Err(Refusal::EmptySlot)
    );
    assert_eq!(
        book(&mut s, "bob", Level::Operator, 5, 8),
        Err(Refusal::InPast)
    );
    assert_eq!(
        book(&mut s, "bob", Level::Operator, 40, 40 + 4 * 60 + 1),
        Err(Refusal::TooLong {
            max_ms: 4 * 60 * MIN
        })
    );
    assert_eq!(
        book(&mut s, "gus", Level::Guest, 40, 50),
        Err(Refusal::Level {
            needed: Level::Operator,
            have: Level::Guest
        })
    );
    // Adjacent slots touch but do not overlap.
    assert!(book(&mut s, "bob", Level::Operator, 30, 40).is_ok());
    assert!(book(&mut s, "bob", Level::Operator, 15, 20).is_ok());
    let slots: Vec<(i64, i64)> = s
        .bookings()
        .iter()
        .map(|b| (b.start.millis() / MIN, b.end.millis() / MIN))
        .collect();
    assert_eq!(slots, vec![(15, 20), (20, 30), (30, 40)]);
    let refused = drain(&mut s)
        .iter()
        .filter(|e| matches!(e.kind, EventKind::BookingRefused { .. }))
        .count();
    assert_eq!(refused, 8, "every refusal is audited");
}

/// Ann holds the token as a walk-in; Bob books 10 to 20 minutes. Ann's deadline moves to
/// Bob's start, she is warned at 5 and 1 minutes before, and at 10 minutes the token is Bob's
/// until 20 minutes, when it goes back to the queue.
#[test]
fn the_booked_user_gets_the_token_at_the_slot_start_after_warnings_to_the_walk_in() {
    let mut s = sup();
    let a = s.handle_connect(t(0), "ann", Level::Operator).unwrap();
    let b = s.handle_connect(t(0), "bob", Level::Operator).unwrap();
    s.handle_request(t(0), a).unwrap();
    assert_eq!(s.holder().unwrap().deadline, t(30 * MIN));
    s.handle_book(t(SEC), "bob", Level::Operator, t(10 * MIN), t(20 * MIN))
        .unwrap();
    assert_eq!(s.holder().unwrap().deadline, t(10 * MIN));
    assert_eq!(s.holder().unwrap().then, ReleaseReason::BookingStart);
    drain(&mut s);
    let mut events = Vec::new();
    let mut now = 0;
    while now < 21 * MIN {
        now += 30 * SEC;
        s.handle_keep_alive(t(now), a).ok();
        s.handle_keep_alive(t(now), b).ok();
        if now == 12 * MIN {
            assert_eq!(
                s.handle_request(t(now), a),
                Ok(Grant::Queued { position: 1 })
            );
        }
        events.extend(drain(&mut s));
    }
    let got: Vec<(i64, String, EventKind)> = events
        .into_iter()
        .map(|e| (e.at.millis() / SEC, e.user, e.kind))
        .collect();
    let warn = |remaining_ms, then| EventKind::Warning { remaining_ms, then };
    assert_eq!(
        got,
        vec![
            (
                300,
                "ann".into(),
                warn(5 * MIN, ReleaseReason::BookingStart)
            ),
            (540, "ann".into(), warn(MIN, ReleaseReason::BookingStart)),
            (600, "ann".into(), released(ReleaseReason::BookingStart)),
            (600, "bob".into(), granted(GrantReason::Booking, 20 * MIN)),
            (720, "ann".into(), EventKind::Queued { position: 1 }),
            (900, "bob".into(), warn(5 * MIN, ReleaseReason::SlotEnd)),
            (1140, "bob".into(), warn(MIN, ReleaseReason::SlotEnd)),
            (1200, "bob".into(), released(ReleaseReason::SlotEnd)),
            (1200, "ann".into(), granted(GrantReason::Promoted, 50 * MIN)),
        ]
    );
}

#[test]
fn the_walk_in_cannot_extend_past_a_booking_and_a_late_booking_warns_at_once() {
    let mut s = sup();
    let a = s.handle_connect(t(0), "ann", Level::Operator).unwrap();
    s.handle_request(t(0), a).unwrap();
    drain(&mut s);
    s.handle_book(t(MIN), "bob", Level::Operator, t(3 * MIN), t(9 * MIN))
        .unwrap();
    let events = kinds(&mut s);
    assert_eq!(
        events[1],
        (
            "ann".into(),
            EventKind::Curtailed {
                deadline: t(3 * MIN)
            }
        )
    );
    assert_eq!(
        events[2],
        (
            "ann".into(),
            EventKind::Warning {
                remaining_ms: 2 * MIN,
                then: ReleaseReason::BookingStart
            }
        )
    );
    assert_eq!(
        s.handle_extend(t(MIN + SEC), a),
        Err(Refusal::NothingToExtend)
    );
}

#[test]
fn a_booked_user_who_arrives_late_gets_the_token_on_connecting_or_asking() {
    let mut s = sup();
    let a = s.handle_connect(t(0), "ann", Level::Operator).unwrap();
    s.handle_book(t(0), "bob", Level::Operator, t(MIN), t(30 * MIN))
        .unwrap();
    s.handle_keep_alive(t(50 * SEC), a).unwrap();
    // Bob is not there at the start: the token stays free for walk-ins.
    s.handle_timeout(t(MIN));
    assert_eq!(s.handle_request(t(MIN + SEC), a), Ok(Grant::Granted));
    assert_eq!(s.holder().unwrap().deadline, t(MIN + SEC + 30 * MIN));
    drain(&mut s);
    let b = s
        .handle_connect(t(2 * MIN), "bob", Level::Operator)
        .unwrap();
    assert_eq!(holder(&s), Some(b));
    assert_eq!(s.holder().unwrap().deadline, t(30 * MIN));
    assert_eq!(
        kinds(&mut s),
        vec![
            (
                "bob".into(),
                EventKind::Connected {
                    level: Level::Operator
                }
            ),
            ("ann".into(), released(ReleaseReason::BookingStart)),
            ("bob".into(), granted(GrantReason::Booking, 30 * MIN)),
        ]
    );
    // Bob releases during his own slot: Ann may take it, and Bob's next request displaces her.
    s.handle_keep_alive(t(2 * MIN), a).unwrap();
    s.handle_release(t(3 * MIN), b).unwrap();
    assert_eq!(s.handle_request(t(3 * MIN), a), Ok(Grant::Granted));
    assert_eq!(
        s.handle_request(t(3 * MIN + 30 * SEC), b),
        Ok(Grant::Granted)
    );
    assert_eq!(holder(&s), Some(b));
}

#[test]
fn a_pre_empting_administrator_is_not_displaced_by_the_booked_user() {
    let mut s = sup();
    let b = s.handle_connect(t(0), "bob", Level::Operator).unwrap();
    let root = s.handle_connect(t(0), "root", Level::Admin).unwrap();
    s.handle_book(t(0), "bob", Level::Operator, t(0), t(20 * MIN))
        .unwrap();
    assert_eq!(holder(&s), Some(b), "a slot that starts now starts at once");
    s.handle_preempt(t(SEC), root).unwrap();
    let second = s
        .handle_connect(t(2 * SEC), "bob", Level::Operator)
        .unwrap();
    assert_eq!(
        s.handle_request(t(3 * SEC), second),
        Ok(Grant::Queued { position: 1 })
    );
    assert_eq!(holder(&s), Some(root));
    // When the administrator lets go, the slot's user has it back.
    s.handle_release(t(4 * SEC), root).unwrap();
    assert_eq!(s.holder().unwrap().user, "bob");
    assert_eq!(s.holder().unwrap().deadline, t(20 * MIN));
}

#[test]
fn commands_need_the_token_but_an_emergency_stop_only_an_operator() {
    let mut s = sup();
    let a = s.handle_connect(t(0), "ann", Level::Operator).unwrap();
    let b = s.handle_connect(t(0), "bob", Level::Operator).unwrap();
    let g = s.handle_connect(t(0), "gus", Level::Guest).unwrap();
    s.handle_request(t(0), a).unwrap();
    drain(&mut s);
    assert_eq!(
        s.handle_command(t(1), a, "stop", CommandClass::Control),
        Ok(())
    );
    assert_eq!(
        s.handle_command(t(2), b, "stop", CommandClass::Control),
        Err(Refusal::NoToken)
    );
    assert_eq!(
        s.handle_command(t(3), b, "emergency-stop", CommandClass::EmergencyStop),
        Ok(())
    );
    let guest = Refusal::Level {
        needed: Level::Operator,
        have: Level::Guest,
    };
    assert_eq!(
        s.handle_command(t(4), g, "emergency-stop", CommandClass::EmergencyStop),
        Err(guest.clone())
    );
    assert_eq!(
        s.handle_command(t(5), g, "hold", CommandClass::Control),
        Err(guest.clone())
    );
    assert_eq!(
        kinds(&mut s),
        vec![
            (
                "ann".into(),
                EventKind::CommandAuthorized {
                    command: "stop".into()
                }
            ),
            (
                "bob".into(),
                EventKind::CommandRefused {
                    command: "stop".into(),
                    refusal: Refusal::NoToken
                }
            ),
            (
                "bob".into(),
                EventKind::CommandAuthorized {
                    command: "emergency-stop".into()
                }
            ),
            (
                "gus".into(),
                EventKind::CommandRefused {
                    command: "emergency-stop".into(),
                    refusal: guest.clone()
                }
            ),
            (
                "gus".into(),
                EventKind::CommandRefused {
                    command: "hold".into(),
                    refusal: guest
                }
            ),
        ]
    );
}

#[test]
fn restored_bookings_keep_their_numbers_and_past_slots_do_not_start_again() {
    let mut s = Supervisor::new(Config::default(), t(100 * MIN)).unwrap();
    s.restore_booking(Booking {
        id: BookingId(7),
        user: "bob".into(),
        start: t(90 * MIN),
        end: t(110 * MIN),
    });
    s.restore_booking(Booking {
        id: BookingId(3),
        user: "bob".into(),
        start: t(120 * MIN),
        end: t(130 * MIN),
    });
    assert_eq!(s.poll_timeout(), Some(t(120 * MIN)));
    let id = s
        .handle_book(
            t(100 * MIN),
            "ann",
            Level::Operator,
            t(130 * MIN),
            t(140 * MIN),
        )
        .unwrap();
    assert_eq!(id, BookingId(8));
    assert_eq!(
        s.handle_book(
            t(100 * MIN),
            "ann",
            Level::Operator,
            t(105 * MIN),
            t(108 * MIN)
        ),
        Err(Refusal::Overlap { id: BookingId(7) })
    );
}

#[test]
fn time_never_runs_backwards() {
    let mut s = sup();
    let a = s
        .handle_connect(t(100 * SEC), "ann", Level::Operator)
        .unwrap();
    s.handle_request(t(10 * SEC), a).unwrap();
    let events = drain(&mut s);
    assert!(events.iter().all(|e| e.at == t(100 * SEC)), "{events:?}");
    assert_eq!(s.now(), t(100 * SEC));
}

#[test]
fn a_booking_is_cancelled_by_its_owner_or_an_administrator_only() {
    let mut s = sup();
    let id = s
        .handle_book(t(0), "ann", Level::Operator, t(10 * MIN), t(20 * MIN))
        .unwrap();
    assert_eq!(
        s.handle_cancel_booking(t(1), "bob", Level::Operator, id),
        Err(Refusal::NotYourBooking { id })
    );
    assert_eq!(
        s.handle_cancel_booking(t(2), "ann", Level::Operator, id),
        Ok(())
    );
    assert!(s.bookings().is_empty());
    assert_eq!(
        s.handle_cancel_booking(t(3), "ann", Level::Operator, id),
        Err(Refusal::NoSuchBooking { id })
    );
    let id = s
        .handle_book(t(4), "ann", Level::Operator, t(10 * MIN), t(20 * MIN))
        .unwrap();
    assert_eq!(
        s.handle_cancel_booking(t(5), "root", Level::Admin, id),
        Ok(())
    );
    let id = s
        .handle_book(t(6), "ann", Level::Operator, t(10 * MIN), t(20 * MIN))
        .unwrap();
    s.handle_timeout(t(20 * MIN));
    assert_eq!(
        s.handle_cancel_booking(t(20 * MIN), "ann", Level::Operator, id),
        Err(Refusal::SlotOver { id })
    );
    let kinds: Vec<&'static str> = drain(&mut s).iter().map(|e| e.kind.name()).collect();
    assert_eq!(
        kinds.iter().filter(|k| **k == "booking-cancelled").count(),
        2
    );
    assert_eq!(kinds.iter().filter(|k| **k == "booking-refused").count(), 3);
}

#[test]
fn cancelling_the_booking_that_cut_a_walk_in_gives_its_deadline_back() {
    let mut s = sup();
    let a = s.handle_connect(t(0), "ann", Level::Operator).unwrap();
    s.handle_request(t(0), a).unwrap();
    let id = s
        .handle_book(t(0), "bob", Level::Operator, t(10 * MIN), t(20 * MIN))
        .unwrap();
    assert_eq!(s.holder().unwrap().deadline, t(10 * MIN));
    drain(&mut s);
    s.handle_cancel_booking(t(SEC), "bob", Level::Operator, id)
        .unwrap();
    assert_eq!(s.holder().unwrap().deadline, t(30 * MIN));
    assert_eq!(s.holder().unwrap().then, ReleaseReason::HoldLimit);
    assert_eq!(
        kinds(&mut s),
        vec![
            ("bob".into(), EventKind::Cancelled { id }),
            (
                "ann".into(),
                EventKind::Extended {
                    deadline: t(30 * MIN)
                }
            ),
        ]
    );
}

#[test]
fn a_holder_whose_running_slot_is_cancelled_becomes_a_walk_in() {
    let mut s = sup();
    let b = s.handle_connect(t(0), "bob", Level::Operator).unwrap();
    let id = s
        .handle_book(t(0), "bob", Level::Operator, t(0), t(3 * 60 * MIN))
        .unwrap();
    assert_eq!(s.holder().unwrap().deadline, t(3 * 60 * MIN));
    s.handle_keep_alive(t(MIN), b).unwrap();
    drain(&mut s);
    s.handle_cancel_booking(t(MIN), "root", Level::Admin, id)
        .unwrap();
    assert_eq!(s.holder().unwrap().deadline, t(31 * MIN));
    assert_eq!(
        kinds(&mut s),
        vec![
            ("root".into(), EventKind::Cancelled { id }),
            (
                "bob".into(),
                EventKind::Curtailed {
                    deadline: t(31 * MIN)
                }
            ),
        ]
    );
}

mod properties {
    use super::*;
    use proptest::prelude::*;

    const USERS: [(&str, Level); 4] = [
        ("gus", Level::Guest),
        ("ann", Level::Operator),
        ("bob", Level::Operator),
        ("root", Level::Admin),
    ];

    #[derive(Debug, Clone)]
    enum Op {
        Connect(usize),
        Disconnect(usize),
        KeepAlive(usize),
        Request(usize),
        Release(usize),
        Extend(usize),
        Preempt(usize),
        Book {
            user: usize,
            start_s: i64,
            len_s: i64,
        },
        Command(usize, bool),
        Cancel {
            user: usize,
            booking: usize,
        },
        Wait(i64),
    }

    fn op() -> impl Strategy<Value = Op> {
        prop_oneof![
            2 => (0..USERS.len()).prop_map(Op::Connect),
            1 => any::<usize>().prop_map(Op::Disconnect),
            3 => any::<usize>().prop_map(Op::KeepAlive),
            3 => any::<usize>().prop_map(Op::Request),
            1 => any::<usize>().prop_map(Op::Release),
            1 => any::<usize>().prop_map(Op::Extend),
            1 => any::<usize>().prop_map(Op::Preempt),
            1 => (0..USERS.len(), -60i64..1200, 1i64..1500)
                .prop_map(|(user, start_s, len_s)| Op::Book { user, start_s, len_s }),
            1 => (any::<usize>(), any::<bool>()).prop_map(|(c, e)| Op::Command(c, e)),
            1 => (0..USERS.len(), any::<usize>()).prop_map(|(user, booking)| Op::Cancel { user, booking }),
            3 => (0i64..180_000).prop_map(Op::Wait),
        ]
    }

    fn config() -> Config {
        Config {
            keep_alive_ms: 60 * SEC,
            grace_ms: 15 * SEC,
            client_quota: 4,
            max_hold_ms: 10 * MIN,
            warnings_ms: vec![5 * MIN, MIN],
            max_booking_ms: 20 * MIN,
        }
    }

    /// The state as rebuilt from the audit events alone.
    #[derive(Debug, Default)]
    struct Replay {
        connected: BTreeSet<ClientId>,
        queued: BTreeSet<ClientId>,
        holder: Option<(ClientId, Time)>,
        last_at: Time,
    }

    impl Replay {
        fn apply(&mut self, e: &Event, limit: i64) -> Result<(), TestCaseError> {
            prop_assert!(e.at >= self.last_at, "events out of time order: {e:?}");
            self.last_at = e.at;
            let c = e.client;
            match &e.kind {
                EventKind::Connected { .. } => {
                    prop_assert!(self.connected.insert(c.unwrap()));
                }
                EventKind::Disconnected { .. } => {
                    let c = c.unwrap();
                    prop_assert!(self.connected.remove(&c));
                    prop_assert!(self.holder.map(|h| h.0) != Some(c), "left holding: {e:?}");
                    self.queued.remove(&c);
                }
                EventKind::Granted { deadline, .. } => {
                    prop_assert!(
                        self.holder.is_none(),
                        "two holders: {e:?} while {:?}",
                        self.holder
                    );
                    let c = c.unwrap();
                    prop_assert!(self.connected.contains(&c));
                    prop_assert!(*deadline > e.at);
                    prop_assert!(
                        deadline.since(e.at) <= limit,
                        "hold longer than the limit: {e:?}"
                    );
                    self.queued.remove(&c);
                    self.holder = Some((c, *deadline));
                }
                EventKind::Extended { deadline } | EventKind::Curtailed { deadline } => {
                    prop_assert_eq!(self.holder.map(|h| h.0), c);
                    prop_assert!(deadline.since(e.at) <= limit);
                    self.holder = Some((c.unwrap(), *deadline));
                }
                EventKind::Released { .. } => {
                    let (holder, deadline) = self.holder.take().unwrap();
                    prop_assert_eq!(Some(holder), c);
                    prop_assert!(e.at <= deadline, "held past the deadline: {e:?}");
                }
                EventKind::Queued { .. } => {
                    prop_assert!(self.queued.insert(c.unwrap()));
                }
                EventKind::Withdrawn => {
                    prop_assert!(self.queued.remove(&c.unwrap()));
                }
                EventKind::Warning { remaining_ms, .. } => {
                    let (holder, deadline) = self.holder.unwrap();
                    prop_assert_eq!(Some(holder), c);
                    prop_assert_eq!(deadline.since(e.at), *remaining_ms);
                }
                _ => {}
            }
            Ok(())
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(400))]

        #[test]
        fn never_two_holders_nobody_past_the_limit_and_the_audit_has_every_transition(
            ops in proptest::collection::vec(op(), 1..120)
        ) {
            let config = config();
            let limit = config.max_hold_ms.max(config.max_booking_ms);
            let lapse = config.keep_alive_ms + config.grace_ms;
            let mut s = Supervisor::new(config, t(0)).unwrap();
            let mut now = 0i64;
            let mut issued: Vec<ClientId> = Vec::new();
            let mut replay = Replay::default();
            let pick = |issued: &Vec<ClientId>, i: usize| issued.get(i % issued.len().max(1)).copied();
            for op in ops {
                now += 1;
                let at = t(now);
                match op {
                    Op::Connect(u) => {
                        if let Ok(c) = s.handle_connect(at, USERS[u].0, USERS[u].1) {
                            issued.push(c);
                        }
                    }
                    Op::Wait(ms) => {
                        now += ms;
                        s.handle_timeout(t(now));
                    }
                    Op::Cancel { user, booking } => {
                        let bookings = s.bookings();
                        if let Some(b) = bookings.get(booking % bookings.len().max(1)) {
                            let _ = s.handle_cancel_booking(at, USERS[user].0, USERS[user].1, b.id);
                        }
                    }
                    Op::Book { user, start_s, len_s } => {
                        let start = at.plus(start_s * SEC);
                        let _ = s.handle_book(at, USERS[user].0, USERS[user].1, start, start.plus(len_s * SEC));
                    }
                    op => {
                        let index = match op {
                            Op::Disconnect(i) | Op::KeepAlive(i) | Op::Request(i) | Op::Release(i)
                            | Op::Extend(i) | Op::Preempt(i) | Op::Command(i, _) => i,
                            _ => 0,
                        };
                        let Some(c) = pick(&issued, index) else { continue };
                        let _ = match op {
                            Op::Disconnect(_) => s.handle_disconnect(at, c).map(|_| ()),
                            Op::KeepAlive(_) => s.handle_keep_alive(at, c),
                            Op::Request(_) => s.handle_request(at, c).map(|_| ()),
                            Op::Release(_) => s.handle_release(at, c),
                            Op::Extend(_) => s.handle_extend(at, c).map(|_| ()),
                            Op::Preempt(_) => s.handle_preempt(at, c).map(|_| ()),
                            Op::Command(_, e) => {
                                let class = if e { CommandClass::EmergencyStop } else { CommandClass::Control };
                                let result = s.handle_command(at, c, "stop", class);
                                if !e && result.is_ok() {
                                    prop_assert!(s.holds(c), "a command without the token was authorized");
                                }
                                result
                            }
                            _ => Ok(()),
                        };
                    }
                }
                while let Some(e) = s.poll_event() {
                    replay.apply(&e, limit)?;
                }
                // The audit alone rebuilds the state.
                let connected: BTreeSet<ClientId> = s.clients().iter().map(|c| c.client).collect();
                prop_assert_eq!(&replay.connected, &connected);
                let queued: BTreeSet<ClientId> = s.queue().iter().map(|q| q.client).collect();
                prop_assert_eq!(&replay.queued, &queued);
                prop_assert_eq!(replay.holder.map(|h| h.0), s.holder().map(|h| h.client));
                // Nobody holds at or past the deadline; a free token has nobody waiting.
                match s.holder() {
                    Some(h) => {
                        prop_assert!(h.deadline > s.now());
                        let level = s.client(h.client).unwrap().level;
                        prop_assert!(level.may_hold_token());
                    }
                    None => prop_assert!(queued.is_empty(), "free token with a queue"),
                }
                prop_assert!(connected.len() <= 4);
                for c in s.clients() {
                    prop_assert!(c.last_seen.plus(lapse) > s.now(), "a silent client is still there");
                }
                let bookings = s.bookings();
                for pair in bookings.windows(2) {
                    prop_assert!(pair[0].end <= pair[1].start, "overlapping bookings {:?}", pair);
                }
            }
        }
    }
}
