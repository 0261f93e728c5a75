//! Property tests: whatever the DAQ delivers (NaN, infinities, gaps), the sensor core sends only
//! finite values, one per step, in step order, and behaves exactly as if each bad value had been
//! the channel's last good one.

use ncs_protocol::time::RefTime;
use proptest::prelude::*;
use sensor_node::{SensorConfig, SensorCore};

#[derive(Clone, Debug)]
enum Raw {
    Good(f64),
    Nan,
    PosInf,
    NegInf,
}

impl Raw {
    fn value(&self) -> f64 {
        match self {
            Raw::Good(v) => *v,
            Raw::Nan => f64::NAN,
            Raw::PosInf => f64::INFINITY,
            Raw::NegInf => f64::NEG_INFINITY,
        }
    }
}

fn raw() -> impl Strategy<Value = Raw> {
    prop_oneof![
        8 => (-30.0..30.0f64).prop_map(Raw::Good),
        1 => Just(Raw::Nan),
        1 => Just(Raw::PosInf),
        1 => Just(Raw::NegInf),
    ]
}

/// (gap before this frame in fast samples, two channel values)
fn frames() -> impl Strategy<Value = Vec<(u64, [Raw; 2])>> {
    proptest::collection::vec(
        (prop_oneof![9 => Just(0u64), 1 => 1..25u64], [raw(), raw()]),
        1..400,
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn only_finite_values_one_per_step_and_bad_values_act_as_held(frames in frames()) {
        let mut config = SensorConfig::default();
        config.velocity.channels = vec![0];
        let mut core = SensorCore::new(&config).unwrap();
        let mut clean = SensorCore::new(&config).unwrap();
        let mut last_good: [Option<f64>; 2] = [None, None];
        let mut last_step = None;
        let mut k_fast = 0u64;
        let mut injected = 0u64;
        for (gap, values) in &frames {
            k_fast += gap;
            let dirty = [values[0].value(), values[1].value()];
            injected += dirty.iter().filter(|v| !v.is_finite()).count() as u64;
            for (held, v) in last_good.iter_mut().zip(dirty) {
                if v.is_finite() {
                    *held = Some(v);
                }
            }
            let now = RefTime::from_nanos(k_fast as i64 * 1_000_000);
            let out = core.handle_sample(now, k_fast, &dirty).unwrap();
            // The clean core sees the held values; until a channel has data it sees what the
            // dirty one sees (nothing usable), so both withhold.
            let substitute = [
                last_good[0].unwrap_or(f64::NAN),
                last_good[1].unwrap_or(f64::NAN),
            ];
            let reference = clean.handle_sample(now, k_fast, &substitute).unwrap();
            prop_assert_eq!(&out, &reference);
            if let Some(sample) = out {
                prop_assert!(sample.outputs.iter().all(|v| v.is_finite()));
                prop_assert_eq!(sample.outputs.len(), 3);
                prop_assert_eq!(sample.k, k_fast / 10);
                prop_assert!(last_step.is_none_or(|last| sample.k > last));
                last_step = Some(sample.k);
            }
            k_fast += 1;
        }
        prop_assert_eq!(core.counters().non_finite_values, injected);
        prop_assert_eq!(core.counters().samples, frames.len() as u64);
    }
}
