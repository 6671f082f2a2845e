//! What a run keeps: a bounded number of records (time, step, control norm, bearing error and,
//! optionally, the positions), planned before the run and checked against a memory limit before
//! anything is allocated.

use super::BearingOperator;
use crate::error::{BearingError, Result};

/// Default cap on the number of records of a run (t = 0 and the end included).
pub const DEFAULT_MAX_RECORDS: usize = 1000;

/// With positions recorded and no explicit `max_records`, the default cap is lowered so that the
/// positions take at most this many bytes (256 MiB; never below 2 records). Why this size: a
/// recorded frame costs a gather into the user's agent order and first-touch page faults, about
/// half an RK4 step of the linear law at 2e5 agents (benches/results/simulate-defaults); at 256
/// MiB the default records of a run cost at most ~1.2x its bare stepping, and a notebook keeps
/// what it receives.
pub const DEFAULT_RECORD_BYTES: u64 = 1 << 28;

/// Environment variable overriding the memory limit for records (bytes; a suffix K, M, G or T
/// multiplies by powers of 1024, e.g. "8G").
pub const MEMORY_LIMIT_ENV: &str = "BEARINGRS_MEMORY_LIMIT";

/// Bytes per record besides the positions: t, step, control norm, bearing error.
const METRIC_BYTES: u64 = 32;

/// The memory limit for a run's records: `$BEARINGRS_MEMORY_LIMIT` when set, else half the
/// physical memory (MemTotal of /proc/meminfo), else None (unknown: only the allocation itself
/// is checked).
pub fn memory_limit_bytes() -> Result<Option<u64>> {
    if let Ok(text) = std::env::var(MEMORY_LIMIT_ENV) {
        return parse_bytes(&text).map(Some).ok_or_else(|| {
            BearingError::parameter(format!(
                "{MEMORY_LIMIT_ENV} = {text:?} is not a byte count (e.g. 8000000000 or 8G)"
            ))
        });
    }
    Ok(physical_memory_bytes().map(|b| b / 2))
}

fn parse_bytes(text: &str) -> Option<u64> {
    let t = text.trim();
    let (digits, scale) = match t.chars().last()?.to_ascii_uppercase() {
        'K' => (&t[..t.len() - 1], 1u64 << 10),
        'M' => (&t[..t.len() - 1], 1 << 20),
        'G' => (&t[..t.len() - 1], 1 << 30),
        'T' => (&t[..t.len() - 1], 1 << 40),
        _ => (t, 1),
    };
    let v: f64 = digits.trim().parse().ok()?;
    let bytes = v * scale as f64;
    (0.0..1.8e19).contains(&bytes).then_some(bytes as u64)
}

fn physical_memory_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kib.checked_mul(1024)
}

/// When a run records (resolved from the options before the run).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecordPlan {
    /// Every k-th accepted step, plus t = 0 and the last state.
    Every(usize),
    /// At most `frames` records evenly spread over the run, t = 0 and the end included: for a
    /// fixed number N of steps the steps floor(j N / (frames - 1)), j = 0..frames-1 (every step
    /// when N < frames); for adaptive steps the first accepted step at or after each time
    /// j t_end / (frames - 1).
    Spread(usize),
    /// At the requested times `t_eval` (this many), by the integrator's continuous extension.
    Times(usize),
}

/// The records of a run. Metrics of the latest record may be filled in one step later (they come
/// out of the next step's first pass); every getter of the driver sees them filled.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Records {
    pub t: Vec<f64>,
    pub steps: Vec<usize>,
    /// (records, n, d) row-major in the user's agent order, empty unless positions are recorded.
    pub positions: Vec<f64>,
    pub control_norm: Vec<f64>,
    pub bearing_error: Vec<f64>,
}

impl Records {
    pub fn len(&self) -> usize {
        self.t.len()
    }
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// Reserves room for `count` records of `frame` position values each (no pages touched).
    pub(crate) fn reserve(&mut self, count: usize, frame: usize) -> Result<()> {
        let fail = |what: &str| {
            BearingError::too_large(format!(
                "cannot allocate the records of this run ({what} for {count} records)"
            ))
        };
        let positions = count
            .checked_mul(frame)
            .ok_or_else(|| fail("position count overflows"))?;
        self.positions
            .try_reserve_exact(positions)
            .map_err(|_| fail("positions"))?;
        // First-touch page faults dominate the cost of a recorded frame (measured: ~10 ms per
        // 3.2 MB frame on 4 KiB pages against ~1 ms for the copy itself): back the reserved
        // records with transparent huge pages where the kernel allows it.
        crate::formation::advise_huge_pages(self.positions.spare_capacity_mut());
        for v in [&mut self.t, &mut self.control_norm, &mut self.bearing_error] {
            v.try_reserve_exact(count).map_err(|_| fail("metrics"))?;
        }
        self.steps
            .try_reserve_exact(count)
            .map_err(|_| fail("metrics"))?;
        Ok(())
    }

    /// Appends a record whose metrics are not known yet (NaN until [`Self::set_metrics`]), with
    /// the positions `internal` (internal order) written in the user's order when given.
    /// `limit`: refuse to grow the records beyond this many bytes.
    pub(crate) fn push_pending(
        &mut self,
        t: f64,
        step: usize,
        positions: Option<(&BearingOperator, &[f64])>,
        limit: Option<u64>,
    ) -> Result<usize> {
        let frame = positions.map_or(0, |(_, x)| x.len());
        if self.t.len() == self.t.capacity()
            || self.positions.capacity() - self.positions.len() < frame
        {
            // Growth beyond the plan (adaptive runs with record_every): check the limit first.
            let count = self.len() as u64 + 1;
            let bytes = count.saturating_mul(frame as u64 * 8 + METRIC_BYTES);
            if let Some(limit) = limit {
                if bytes > limit {
                    return Err(BearingError::too_large(format!(
                        "the records of this run reached {count} frames ({bytes} bytes), above the memory limit of \
                         {limit} bytes: record fewer frames (max_records, a larger record_every) or \
                         record_positions=False, or raise the limit (memory_limit or ${MEMORY_LIMIT_ENV})"
                    )));
                }
            }
            let grow = self.len().max(16);
            self.reserve(grow, frame)?;
        }
        self.t.push(t);
        self.steps.push(step);
        self.control_norm.push(f64::NAN);
        self.bearing_error.push(f64::NAN);
        if let Some((op, x)) = positions {
            op.append_user_order(x, &mut self.positions);
        }
        Ok(self.len() - 1)
    }

    pub(crate) fn set_metrics(&mut self, index: usize, control_norm: f64, bearing_error: f64) {
        self.control_norm[index] = control_norm;
        self.bearing_error[index] = bearing_error;
    }
}

/// Resolves the recording options of a run into a plan and the number of records to reserve,
/// refusing (ResourceLimitError) a plan whose records would not fit under `limit`.
///
/// - `record_every = Some(k)`: [`RecordPlan::Every`]; `max_records` is then ignored.
/// - else `max_records` (>= 2), by default [`DEFAULT_MAX_RECORDS`] lowered so that recorded
///   positions stay below [`DEFAULT_RECORD_BYTES`]: [`RecordPlan::Spread`].
///
/// `planned_steps`: the step count of a fixed-step run (None: adaptive, unknown). `frame`: the
/// position values per record (n d), 0 when positions are not recorded.
pub(crate) fn plan_records(
    record_every: Option<usize>,
    max_records: Option<usize>,
    planned_steps: Option<usize>,
    frame: usize,
    limit: Option<u64>,
) -> Result<(RecordPlan, usize)> {
    let frame_bytes = frame as u64 * 8;
    let (plan, count) = match record_every {
        Some(0) => return Err(BearingError::parameter("record_every must be >= 1")),
        Some(k) => {
            // t = 0, every multiple of k, and the last state (plus an early stop).
            let count = planned_steps.map_or(2, |n| n / k + 3);
            (RecordPlan::Every(k), count)
        }
        None => {
            let frames = match max_records {
                Some(k) if k < 2 => {
                    return Err(BearingError::parameter(format!(
                        "max_records must be >= 2 (the start and the end of the run are always recorded); got {k}"
                    )))
                }
                Some(k) => k,
                None if frame_bytes > 0 => {
                    DEFAULT_MAX_RECORDS.min((DEFAULT_RECORD_BYTES / frame_bytes).max(2).min(usize::MAX as u64) as usize)
                }
                None => DEFAULT_MAX_RECORDS,
            };
            let count = match planned_steps {
                Some(n) => frames.min(n.saturating_add(1)),
                None => frames.saturating_add(1),
            };
            (RecordPlan::Spread(frames), count)
        }
    };
    let bytes = (count as u64).saturating_mul(frame_bytes + METRIC_BYTES);
    if let Some(limit) = limit {
        if bytes > limit {
            let gib = bytes as f64 / (1u64 << 30) as f64;
            return Err(BearingError::too_large(format!(
                "recording {count} frames{} needs {bytes} bytes ({gib:.1} GiB), above the memory limit of {limit} bytes \
                 (default: half the physical memory; override with memory_limit or ${MEMORY_LIMIT_ENV}): record fewer \
                 frames (max_records, a larger record_every) or record_positions=False",
                if frame > 0 { format!(" of {frame} coordinates") } else { String::new() },
            )));
        }
    }
    Ok((plan, count))
}

/// For [`RecordPlan::Spread`] over `steps` fixed steps: the j-th recorded step.
pub(crate) fn spread_step(j: usize, frames: usize, steps: usize) -> usize {
    if steps < frames {
        return j;
    }
    ((j as u128 * steps as u128) / (frames as u128 - 1)) as usize
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_steps_are_even_distinct_and_include_both_ends() {
        for (frames, steps) in [
            (1000usize, 43_091usize),
            (5, 4),
            (5, 5),
            (2, 1),
            (2, 7),
            (1000, 999),
            (1000, 1000),
        ] {
            let recorded: Vec<usize> = (0..frames)
                .map(|j| spread_step(j, frames, steps))
                .take_while(|&s| s <= steps)
                .collect();
            assert_eq!(recorded[0], 0);
            assert_eq!(*recorded.last().unwrap(), steps, "{frames} {steps}");
            assert!(recorded.windows(2).all(|w| w[1] > w[0]));
            assert_eq!(recorded.len(), frames.min(steps + 1));
            // Gaps differ by at most one step.
            let gaps: Vec<usize> = recorded.windows(2).map(|w| w[1] - w[0]).collect();
            let (lo, hi) = (gaps.iter().min().unwrap(), gaps.iter().max().unwrap());
            assert!(hi - lo <= 1, "{frames} {steps}: {lo}..{hi}");
        }
    }

    #[test]
    fn plans_refuse_records_over_the_limit_naming_the_size() {
        // 1000 frames of 2e5 x 3 positions: 4.8 GB plus metrics.
        match plan_records(None, Some(1000), Some(10_000), 600_000, Some(1 << 30)) {
            Err(BearingError::TooLarge(m)) => {
                assert!(
                    m.contains("4800032000 bytes") && m.contains("max_records"),
                    "{m}"
                );
            }
            other => panic!("{other:?}"),
        }
        // The default lowers the cap to stay under 256 MiB of positions.
        let (plan, count) = plan_records(None, None, Some(10_000), 600_000, Some(1 << 40)).unwrap();
        assert_eq!(plan, RecordPlan::Spread(55));
        assert_eq!(count, 55);
        assert_eq!(
            plan_records(None, None, Some(10), 8, None).unwrap(),
            (RecordPlan::Spread(1000), 11)
        );
        assert_eq!(
            plan_records(Some(7), None, Some(34), 8, None).unwrap(),
            (RecordPlan::Every(7), 7)
        );
        assert!(matches!(
            plan_records(Some(0), None, Some(3), 8, None),
            Err(BearingError::InvalidParameter(_))
        ));
        assert!(matches!(
            plan_records(None, Some(1), Some(3), 8, None),
            Err(BearingError::InvalidParameter(_))
        ));
        // Metrics alone count too: a billion records of metrics do not fit in 1 GiB.
        assert!(matches!(
            plan_records(Some(1), None, Some(1_000_000_000), 0, Some(1 << 30)),
            Err(BearingError::TooLarge(_))
        ));
    }

    #[test]
    fn byte_counts_parse_with_suffixes() {
        assert_eq!(parse_bytes("8000"), Some(8000));
        assert_eq!(parse_bytes("8G"), Some(8 << 30));
        assert_eq!(parse_bytes(" 1.5k "), Some(1536));
        assert_eq!(parse_bytes("lots"), None);
        assert_eq!(parse_bytes("-1"), None);
        assert_eq!(parse_bytes("1e30"), None);
    }
}
