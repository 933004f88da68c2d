//! Byte counts for people: `1.5 MiB`, the one spelling every command prints.

/// `b` in B, KiB, MiB or GiB (one decimal past bytes).
pub fn human(b: u64) -> String {
    match b {
        b if b >= 1 << 30 => format!("{:.1} GiB", b as f64 / (1u64 << 30) as f64),
        b if b >= 1 << 20 => format!("{:.1} MiB", b as f64 / (1u64 << 20) as f64),
        b if b >= 1 << 10 => format!("{:.1} KiB", b as f64 / 1024.0),
        b => format!("{b} B"),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn units_switch_at_powers_of_1024() {
        assert_eq!(super::human(1023), "1023 B");
        assert_eq!(super::human(1536), "1.5 KiB");
        assert_eq!(super::human(3 << 20), "3.0 MiB");
        assert_eq!(super::human(5 << 30), "5.0 GiB");
    }
}
