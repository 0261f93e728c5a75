//! The nearest Linux `tc qdisc ... netem ...` command for a profile.
//!
//! Used by `netem-relay tc` and `scripts/netem.sh` to run the same experiment on kernel netem.
//! Whatever the kernel cannot express is left out of the command and listed in
//! [`TcCommand::unsupported`] with the reason, so a caller can refuse, warn, or accept the
//! difference knowingly; nothing is silently approximated.

use core::fmt;

use crate::profile::{Distribution, LossConfig, Profile};
use crate::units::Probability;

/// A feature of the profile that kernel netem cannot express.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Unsupported {
    /// The profile key, e.g. `delay.preserve-order`.
    pub feature: &'static str,
    /// Why netem cannot do it, and what the command does instead.
    pub reason: &'static str,
}

/// A `tc` command line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TcCommand {
    /// Arguments after `tc`.
    pub args: Vec<String>,
    /// Profile features left out.
    pub unsupported: Vec<Unsupported>,
}

impl fmt::Display for TcCommand {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "tc {}", self.args.join(" "))
    }
}

fn with_correlation(
    args: &mut Vec<String>,
    keyword: &str,
    p: Probability,
    correlation: Probability,
) {
    args.push(keyword.into());
    args.push(p.to_string());
    if !correlation.is_zero() {
        args.push(correlation.to_string());
    }
}

/// Where a netem qdisc goes: the root of the device (it shapes every packet the device sends),
/// or one band of a [`prio_root`] that only the packets a [`port_filter`] picks reach.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Attach {
    /// `root`: every egress packet of the device.
    Root,
    /// `parent 1:BAND handle BAND0:`: band `BAND` (4 or above) of the prio root.
    Band(u8),
}

/// The bands of the prio root [`prio_root`] installs: the kernel's three default bands (every
/// unfiltered packet, in its usual priority order, unshaped) and one netem band per direction.
pub const PRIO_BANDS: u8 = 5;

/// The band the uplink's netem sits in under [`prio_root`].
pub const UPLINK_BAND: u8 = 4;

/// The band the downlink's netem sits in under [`prio_root`].
pub const DOWNLINK_BAND: u8 = 5;

/// The command that installs a `prio` root qdisc on `device` with [`PRIO_BANDS`] bands: the
/// kernel's default priority map sends every packet to bands 1 to 3, which have no netem, so
/// only what a [`port_filter`] moves to a netem band is shaped (clock sync, ssh and the rest
/// of the host's traffic are not).
pub fn prio_root(device: &str) -> TcCommand {
    let mut args = words(&[
        "qdisc", "replace", "dev", device, "root", "handle", "1:", "prio",
    ]);
    args.push("bands".into());
    args.push(PRIO_BANDS.to_string());
    args.push("priomap".into());
    // Linux's default priomap (TC_PRIO_* to bands 0..2), so unfiltered traffic keeps its order.
    args.extend(
        [
            "1", "2", "2", "2", "1", "2", "0", "0", "1", "1", "1", "1", "1", "1", "1", "1",
        ]
        .map(String::from),
    );
    TcCommand {
        args,
        unsupported: Vec::new(),
    }
}

/// The command that sends UDP datagrams to destination port `port` into netem band `band` of
/// the [`prio_root`] (`ipv6` selects the IPv6 header's fields).
pub fn port_filter(device: &str, band: u8, port: u16, ipv6: bool) -> TcCommand {
    let (protocol, header) = if ipv6 { ("ipv6", "ip6") } else { ("ip", "ip") };
    let mut args = words(&[
        "filter", "replace", "dev", device, "parent", "1:", "protocol", protocol, "prio",
    ]);
    args.push(band.to_string());
    args.extend(words(&[
        "u32", "match", header, "protocol", "17", "0xff", "match", header,
    ]));
    args.push("dport".into());
    args.push(port.to_string());
    args.push("0xffff".into());
    args.push("flowid".into());
    args.push(format!("1:{band}"));
    TcCommand {
        args,
        unsupported: Vec::new(),
    }
}

fn words(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| s.to_string()).collect()
}

/// The command that installs `profile` as the root qdisc of `device` (`replace`, so it works
/// whether or not a qdisc is there).
pub fn netem_command(profile: &Profile, device: &str) -> TcCommand {
    netem_command_at(profile, device, Attach::Root)
}

/// The command that installs `profile` as a netem qdisc of `device` at `attach`.
pub fn netem_command_at(profile: &Profile, device: &str, attach: Attach) -> TcCommand {
    let mut args = words(&["qdisc", "replace", "dev", device]);
    match attach {
        Attach::Root => args.push("root".into()),
        Attach::Band(band) => {
            args.push("parent".into());
            args.push(format!("1:{band}"));
            args.push("handle".into());
            args.push(format!("{band}0:"));
        }
    }
    args.push("netem".into());
    let mut unsupported = Vec::new();
    let mut skip = |feature, reason| unsupported.push(Unsupported { feature, reason });

    if let Some(limit) = profile.link.as_ref().and_then(|l| l.limit_packets) {
        args.push("limit".into());
        args.push(limit.to_string());
        skip(
            "link.limit-packets",
            "netem's limit counts every packet held, including those still in their delay, not the bottleneck backlog; emitted as `limit` anyway",
        );
    }

    let d = &profile.delay;
    if !d.base.is_zero() || !d.jitter.is_zero() {
        args.push("delay".into());
        args.push(d.base.to_string());
        if !d.jitter.is_zero() {
            args.push(d.jitter.to_string());
            match d.distribution {
                Distribution::Uniform => {}
                Distribution::Normal => args.extend(["distribution".into(), "normal".into()]),
                Distribution::Pareto => args.extend(["distribution".into(), "pareto".into()]),
                Distribution::Paretonormal => {
                    args.extend(["distribution".into(), "paretonormal".into()])
                }
                Distribution::Laplace => skip(
                    "delay.distribution = laplace",
                    "netem has no laplace table; the command uses netem's uniform",
                ),
            }
        }
    }
    if !d.correlation.is_zero() && !d.jitter.is_zero() {
        skip(
            "delay.correlation",
            "netem's delay correlation mixes uniforms and shrinks the jitter; it is not an AR(1), so it is left out",
        );
    }
    if d.histogram.is_some() {
        skip(
            "delay.histogram",
            "needs a custom distribution table; only the base delay is emitted",
        );
    }
    if d.trace.is_some() {
        skip(
            "delay.trace",
            "netem cannot replay per-packet delays; only the base delay is emitted",
        );
    }
    if d.preserve_order {
        skip(
            "delay.preserve-order",
            "netem reorders packets whenever jitter exceeds their spacing",
        );
    }

    match &profile.loss {
        LossConfig::None => {}
        LossConfig::Bernoulli(b) => {
            args.push("loss".into());
            with_correlation(&mut args, "random", b.probability, b.correlation);
        }
        LossConfig::GilbertElliott(ge) => match ge.params() {
            Ok(p) => {
                args.extend(["loss".into(), "gemodel".into()]);
                for value in [p.p, p.r, p.loss_in_bad, p.loss_in_good] {
                    args.push(
                        Probability::new(value.clamp(0.0, 1.0))
                            .unwrap_or_default()
                            .to_string(),
                    );
                }
            }
            Err(_) => skip("loss", "invalid gilbert-elliott parameters"),
        },
        LossConfig::FourState(fs) => {
            let p = fs.params();
            args.extend(["loss".into(), "state".into()]);
            for value in [p.p13, p.p31, p.p32, p.p23, p.p14] {
                args.push(
                    Probability::new(value.clamp(0.0, 1.0))
                        .unwrap_or_default()
                        .to_string(),
                );
            }
        }
        LossConfig::Pattern(_) => skip("loss.pattern", "netem has no deterministic loss pattern"),
    }

    if !profile.corrupt.probability.is_zero() {
        with_correlation(
            &mut args,
            "corrupt",
            profile.corrupt.probability,
            profile.corrupt.correlation,
        );
    }
    if !profile.duplicate.probability.is_zero() {
        with_correlation(
            &mut args,
            "duplicate",
            profile.duplicate.probability,
            profile.duplicate.correlation,
        );
    }
    if !profile.reorder.probability.is_zero() {
        with_correlation(
            &mut args,
            "reorder",
            profile.reorder.probability,
            profile.reorder.correlation,
        );
        args.push("gap".into());
        args.push(profile.reorder.gap.max(1).to_string());
    }

    if let Some(link) = &profile.link {
        args.push("rate".into());
        args.push(link.rate.to_string());
        if link.packet_overhead != 0 {
            args.push(link.packet_overhead.to_string());
        }
        if link.limit_bytes.is_some() {
            skip("link.limit-bytes", "netem limits packets, not bytes");
        }
        if link.max_sojourn.is_some() {
            skip("link.max-sojourn", "netem has no sojourn limit");
        }
        if link.cross_traffic.is_some() {
            skip(
                "link.cross-traffic",
                "the kernel does not generate background traffic; run a traffic generator on the path",
            );
        }
    }
    if profile.step_fifo.is_some() {
        skip(
            "step-fifo",
            "netem has no arrival-driven FIFO; its delays are timed",
        );
    }
    TcCommand { args, unsupported }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn command(toml_text: &str) -> TcCommand {
        let profile: Profile = toml::from_str(toml_text).unwrap();
        profile.check().unwrap();
        netem_command(&profile, "eth0")
    }

    #[test]
    fn a_band_netem_sits_under_the_prio_root_and_the_filter_picks_udp_to_one_port() {
        let profile: Profile = toml::from_str("[delay]\nbase = \"10ms\"\n").unwrap();
        assert_eq!(
            netem_command_at(&profile, "eth0", Attach::Band(UPLINK_BAND)).to_string(),
            "tc qdisc replace dev eth0 parent 1:4 handle 40: netem delay 10ms"
        );
        assert_eq!(
            prio_root("eth0").to_string(),
            "tc qdisc replace dev eth0 root handle 1: prio bands 5 priomap 1 2 2 2 1 2 0 0 1 1 1 1 1 1 1 1"
        );
        assert_eq!(
            port_filter("eth0", DOWNLINK_BAND, 7004, false).to_string(),
            "tc filter replace dev eth0 parent 1: protocol ip prio 5 u32 match ip protocol 17 0xff \
             match ip dport 7004 0xffff flowid 1:5"
        );
        assert!(
            port_filter("eth0", UPLINK_BAND, 7002, true)
                .to_string()
                .contains(
                    "protocol ipv6 prio 4 u32 match ip6 protocol 17 0xff match ip6 dport 7002"
                )
        );
    }

    #[test]
    fn delay_loss_and_reorder() {
        let c = command(
            r#"
            [delay]
            base = "10ms"
            jitter = "1500us"
            distribution = "normal"
            [loss]
            model = "bernoulli"
            probability = "5%"
            correlation = "25%"
            [reorder]
            probability = "25%"
            correlation = "50%"
            gap = 5
            "#,
        );
        assert_eq!(
            c.to_string(),
            "tc qdisc replace dev eth0 root netem delay 10ms 1500us distribution normal \
             loss random 5% 25% reorder 25% 50% gap 5"
        );
        assert!(c.unsupported.is_empty());
    }

    #[test]
    fn markov_models_rate_and_unsupported_features() {
        let c = command(
            r#"
            [delay]
            base = "20ms"
            preserve-order = true
            [loss]
            model = "gilbert-elliott"
            p = "1%"
            r = "25%"
            [link]
            rate = "10mbit"
            packet-overhead = 14
            limit-bytes = 2048
            "#,
        );
        assert_eq!(
            c.to_string(),
            "tc qdisc replace dev eth0 root netem delay 20ms loss gemodel 1% 25% 100% 0% rate 10mbit 14"
        );
        let features: Vec<_> = c.unsupported.iter().map(|u| u.feature).collect();
        assert_eq!(features, ["delay.preserve-order", "link.limit-bytes"]);

        let c = command(
            "[loss]\nmodel = \"four-state\"\np13 = \"2%\"\np31 = \"30%\"\np32 = \"40%\"\np23 = \"50%\"\np14 = \"1%\"\n",
        );
        assert_eq!(
            c.to_string(),
            "tc qdisc replace dev eth0 root netem loss state 2% 30% 40% 50% 1%"
        );
        let c = command("[loss]\nmodel = \"pattern\"\npattern = \"011\"\n");
        assert_eq!(c.unsupported[0].feature, "loss.pattern");
    }
}
