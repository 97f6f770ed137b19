//! Bus load of a drive layout: frame lengths with worst-case bit stuffing (a classic CAN 2.0A
//! frame with `n` data bytes is at most `55 + 10 n` bit times including the interframe space),
//! the SYNC and each drive's cyclic PDOs, per bus, at the cycle rate.

use std::collections::BTreeMap;

use thiserror::Error;

/// Worst-case bit times of a classic 2.0A data frame with `data_bytes` bytes.
pub fn frame_bits(data_bytes: usize) -> u32 {
    55 + 10 * data_bytes as u32
}

/// The cyclic traffic of one drive per cycle: PDO payload sizes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DriveTraffic {
    pub rpdo_bytes: Vec<usize>,
    pub tpdo_bytes: Vec<usize>,
}

/// Load of one bus.
#[derive(Debug, Clone, PartialEq)]
pub struct BusLoad {
    pub interface: String,
    pub drives: usize,
    pub frames_per_cycle: usize,
    pub bits_per_cycle: u32,
    /// Time on the wire per cycle.
    pub busy_us: f64,
    pub cycle_us: f64,
    /// `busy / cycle`.
    pub load: f64,
}

#[derive(Debug, Clone, PartialEq, Error)]
#[error("bus {interface}: {frames} frames ({bits} bit times, {busy_us:.0} us) every {cycle_us:.0} us is {percent:.1}% load, over the {limit_percent:.0}% limit; {suggestion}")]
pub struct Overloaded {
    pub interface: String,
    pub frames: usize,
    pub bits: u32,
    pub busy_us: f64,
    pub cycle_us: f64,
    pub percent: f64,
    pub limit_percent: f64,
    pub suggestion: String,
}

/// The most a bus may be loaded.
pub const MAX_LOAD: f64 = 0.8;

/// The load of every bus of a layout: `(interface, traffic)` per drive, one SYNC per cycle per
/// bus.
pub fn bus_loads(
    drives: &[(String, DriveTraffic)],
    bitrate_bps: u32,
    cycle_hz: f64,
) -> Vec<BusLoad> {
    let mut buses: BTreeMap<&str, Vec<&DriveTraffic>> = BTreeMap::new();
    for (interface, traffic) in drives {
        buses.entry(interface.as_str()).or_default().push(traffic);
    }
    let cycle_us = 1e6 / cycle_hz;
    buses
        .into_iter()
        .map(|(interface, traffic)| {
            let mut frames = 1; // SYNC
            let mut bits = frame_bits(0);
            for t in &traffic {
                for &b in t.rpdo_bytes.iter().chain(&t.tpdo_bytes) {
                    frames += 1;
                    bits += frame_bits(b);
                }
            }
            let busy_us = f64::from(bits) * 1e6 / f64::from(bitrate_bps);
            BusLoad {
                interface: interface.to_string(),
                drives: traffic.len(),
                frames_per_cycle: frames,
                bits_per_cycle: bits,
                busy_us,
                cycle_us,
                load: busy_us / cycle_us,
            }
        })
        .collect()
}

/// Refuse a layout with any bus over [`MAX_LOAD`], with the figures and a suggestion.
pub fn check_layout(loads: &[BusLoad]) -> Result<(), Overloaded> {
    for l in loads {
        if l.load > MAX_LOAD {
            // How many drives would fit on a bus at this rate.
            let per_drive = f64::from(l.bits_per_cycle - frame_bits(0)) / l.drives as f64;
            let budget = MAX_LOAD * l.cycle_us * (f64::from(l.bits_per_cycle) / l.busy_us)
                - f64::from(frame_bits(0));
            let fit = (budget / per_drive).floor().max(0.0) as usize;
            let rate = MAX_LOAD * 1e6 / l.busy_us;
            return Err(Overloaded {
                interface: l.interface.clone(),
                frames: l.frames_per_cycle,
                bits: l.bits_per_cycle,
                busy_us: l.busy_us,
                cycle_us: l.cycle_us,
                percent: l.load * 100.0,
                limit_percent: MAX_LOAD * 100.0,
                suggestion: format!(
                    "put at most {fit} drives on a bus at this rate, lower the cycle rate to {rate:.0} Hz, shorten the PDOs, or use CAN FD"
                ),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layout(
        buses: usize,
        per_bus: usize,
        rpdo: usize,
        tpdo: usize,
    ) -> Vec<(String, DriveTraffic)> {
        (0..buses * per_bus)
            .map(|k| {
                (
                    format!("vcan{}", k / per_bus),
                    DriveTraffic {
                        rpdo_bytes: vec![rpdo],
                        tpdo_bytes: vec![tpdo],
                    },
                )
            })
            .collect()
    }

    #[test]
    fn the_issues_arithmetic_holds() {
        assert_eq!(
            (frame_bits(8), frame_bits(6), frame_bits(0)),
            (135, 115, 55)
        );
        // 18 drives with 8-byte PDOs on one bus: 36 x 135 + 55 = 4915 us per cycle.
        let one = bus_loads(&layout(1, 18, 8, 8), 1_000_000, 1000.0);
        assert_eq!(one[0].bits_per_cycle, 4915);
        assert!((one[0].busy_us - 4915.0).abs() < 1e-9);
        let err = check_layout(&one).unwrap_err();
        assert!(err.to_string().contains("491.5% load"), "{err}");
        assert!(
            err.suggestion.contains("at most 2 drives"),
            "{}",
            err.suggestion
        );
        // One bus per leg, 6-byte PDOs: 3 x (115 + 115) + 55 = 745 us: 74.5%.
        let per_leg = bus_loads(&layout(6, 3, 6, 6), 1_000_000, 1000.0);
        assert_eq!(per_leg.len(), 6);
        assert!(per_leg
            .iter()
            .all(|l| (l.load - 0.745).abs() < 1e-12 && l.frames_per_cycle == 7));
        assert!(check_layout(&per_leg).is_ok());
        // 8-byte TPDOs: 805 us, over 80%.
        assert!(check_layout(&bus_loads(&layout(6, 3, 6, 8), 1_000_000, 1000.0)).is_err());
    }
}
