//! Tests of `emit`, beside it.

use super::*;

#[test]
fn numbers_round_trip() {
    for v in [4.7e-6, 0.05, 1.1, 2.0, 30.0, 1e-3, 123456789.0] {
        assert_eq!(num(v).parse::<f64>().unwrap(), v, "{}", num(v));
    }
    assert_eq!(num(4.7e-6), "4.7e-6");
}

#[test]
fn csv_quotes_what_needs_it() {
    assert_eq!(csv_field("a,b"), "\"a,b\"");
    assert_eq!(csv_field("say \"hi\""), "\"say \"\"hi\"\"\"");
    assert_eq!(csv_field("plain"), "plain");
}

#[test]
fn comments_stay_on_one_line() {
    assert_eq!(comment("a\nb {c} \\"), "a b (c) ");
}
