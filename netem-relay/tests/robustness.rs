//! Bad input never panics: parsers return errors, the engine counts and drops.

use ncs_protocol::time::LocalTime;
use netem_relay::delay::parse_trace_csv;
use netem_relay::profile::TraceUnit;
use netem_relay::{Impairment, Probability, Profile, Rate, Span};
use proptest::prelude::*;

proptest! {
    // A fixed seed: the suite is deterministic like every other test here; no regression files.
    #![proptest_config(ProptestConfig {
        cases: 512,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x006e_6574_656d),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn unit_parsers_never_panic(text in ".{0,24}") {
        let _ = text.parse::<Span>();
        let _ = text.parse::<Probability>();
        let _ = text.parse::<Rate>();
    }

    #[test]
    fn parsed_spans_round_trip_through_display(ns in 0u64..10_000_000_000_000) {
        let span = Span::from_nanos(ns);
        prop_assert_eq!(span.to_string().parse::<Span>().ok(), Some(span));
    }

    #[test]
    fn trace_parser_never_panics(text in "[0-9a-z,.#\\n -]{0,200}", column in proptest::option::of("[a-z]{1,4}")) {
        let _ = parse_trace_csv(&text, column.as_deref(), TraceUnit::Ms);
    }

    #[test]
    fn profile_parser_never_panics(text in "[\\[\\]a-z=\"%0-9. \\n-]{0,120}") {
        if let Ok(p) = Profile::from_toml_str(&text) {
            let _ = p.check();
        }
    }

    /// Arbitrary sizes, times that jump back and forth, every stage switched on.
    #[test]
    fn engine_survives_arbitrary_traffic(events in proptest::collection::vec((0i64..50_000_000, 0usize..3000), 1..200)) {
        let profile = Profile::from_toml_str(
            "max-packet-size = 1500\n\
             [delay]\nbase = \"5ms\"\njitter = \"5ms\"\ndistribution = \"pareto\"\ncorrelation = \"50%\"\n\
             [loss]\nmodel = \"four-state\"\np13 = \"5%\"\np31 = \"50%\"\np32 = \"20%\"\np23 = \"30%\"\np14 = \"1%\"\n\
             [duplicate]\nprobability = \"20%\"\n[corrupt]\nprobability = \"20%\"\n\
             [reorder]\nprobability = \"10%\"\ngap = 3\n\
             [link]\nrate = \"1mbit\"\npacket-overhead = -20\nlimit-bytes = 4000\nmax-sojourn = \"30ms\"\n\
             cross-traffic = { rate = \"500kbit\", packet-size = 300 }\n\
             [step-fifo]\ndepth = 2\ndrop-probability = \"10%\"\ndrop-selects = \"random\"\n",
        ).unwrap();
        let mut e = Impairment::<usize>::new(profile, 3).unwrap();
        let mut released = 0u64;
        for (i, (t, size)) in events.iter().enumerate() {
            let now = LocalTime::from_nanos(*t);
            let _ = e.handle_arrival(now, vec![7; *size], i);
            while e.poll_release(now).is_some() {
                released += 1;
            }
        }
        let s = e.stats();
        prop_assert_eq!(s.forwarded, released);
        prop_assert_eq!(s.arrivals + s.duplicated, s.forwarded + s.dropped.total() + e.held() as u64);
    }
}
