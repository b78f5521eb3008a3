//! `retroloc demo`: a short run prints the live map's signed-in address
//! first among its URLs, then the accuracy summary.

use crate::support::retroloc_ok;

#[test]
fn a_short_demo_prints_the_live_map_first_and_a_summary() {
    let dir = tempfile::tempdir().unwrap();
    let out = retroloc_ok(dir.path(), &["demo", "--wearables", "1", "--seconds", "1"]);
    let urls: Vec<&str> = out
        .lines()
        .skip_while(|l| !l.starts_with("open while it runs:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .collect();
    assert!(
        urls.first()
            .is_some_and(|l| l.trim_start().starts_with("live map")),
        "the live map comes first: {urls:?}\n{out}"
    );
    let map = urls[0].split_whitespace().last().unwrap();
    assert!(
        map.starts_with("http://127.0.0.1:") && map.contains("/?building=paper-lab#token=rlt_"),
        "a signed-in address whose token is in the fragment: {map}"
    );
    assert!(out.contains("summary: 1 wearables"), "{out}");
}
