//! The machine's memory, for refusing work that cannot fit before allocating it (issue 34): a
//! config whose envs, replay or rollout would need more than the machine has is an error that
//! names the estimate, never an abort from the allocator minutes into a run.

/// Bytes of memory this process could allocate now without swapping: `MemAvailable` of
/// `/proc/meminfo` on Linux, `None` where it cannot be read (the checks are then skipped); at
/// most `COOPMERGE_MAX_MEMORY` bytes where that variable is set (a share of a machine others
/// use too, or the fuzz targets' 1 GiB; a value that is not a byte count is ignored).
pub fn available_bytes() -> Option<u64> {
    let cap = std::env::var("COOPMERGE_MAX_MEMORY")
        .ok()
        .and_then(|v| v.trim().parse::<u64>().ok());
    let machine = (|| {
        let text = std::fs::read_to_string("/proc/meminfo").ok()?;
        let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
        let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
        kib.checked_mul(1024)
    })();
    match (machine, cap) {
        (Some(m), Some(c)) => Some(m.min(c)),
        (m, c) => m.or(c),
    }
}

/// `bytes` in GiB with two decimals, for messages.
pub fn gib(bytes: u64) -> String {
    format!("{:.2} GiB", bytes as f64 / (1u64 << 30) as f64)
}

/// An estimate of the memory some work needs, by part.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Estimate {
    pub parts: Vec<(String, u64)>,
}

impl Estimate {
    pub fn add(&mut self, part: impl Into<String>, bytes: u64) {
        self.parts.push((part.into(), bytes));
    }

    pub fn total(&self) -> u64 {
        self.parts.iter().fold(0u64, |t, p| t.saturating_add(p.1))
    }

    /// `Err` with the estimate by part when it exceeds `available` bytes.
    pub fn check(&self, available: Option<u64>) -> Result<(), String> {
        let Some(avail) = available else {
            return Ok(());
        };
        let total = self.total();
        if total <= avail {
            return Ok(());
        }
        let parts: Vec<String> = self
            .parts
            .iter()
            .filter(|p| p.1 > 0)
            .map(|(name, b)| format!("{name} {}", gib(*b)))
            .collect();
        Err(format!(
            "needs about {} ({}) but this machine has {} available",
            gib(total),
            parts.join(", "),
            gib(avail)
        ))
    }
}

/// `a * b * c` bytes, saturating (the estimates of absurd configs must not wrap).
pub fn product(factors: &[u64]) -> u64 {
    factors.iter().fold(1u64, |p, &f| p.saturating_mul(f))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_estimate_over_the_available_memory_names_its_parts() {
        let mut e = Estimate::default();
        e.add("replay", 3 << 30);
        e.add("envs", 1 << 29);
        assert_eq!(e.total(), (3 << 30) + (1 << 29));
        assert!(e.check(Some(4 << 30)).is_ok());
        assert!(e.check(None).is_ok());
        let m = e.check(Some(1 << 30)).unwrap_err();
        assert_eq!(
            m,
            "needs about 3.50 GiB (replay 3.00 GiB, envs 0.50 GiB) but this machine has 1.00 GiB available"
        );
        assert_eq!(product(&[u64::MAX, 3]), u64::MAX);
    }

    #[test]
    fn this_machine_reports_its_available_memory() {
        if cfg!(target_os = "linux") {
            let b = available_bytes().expect("/proc/meminfo has MemAvailable");
            assert!(b > 1 << 20, "{b} bytes available");
        }
    }
}
