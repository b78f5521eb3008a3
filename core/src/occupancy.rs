//! Which zone and floor a user is in, from their fixes, with hysteresis:
//! [`Occupancy`] turns a user's positions into `enter`, `exit` and floor
//! changes that do not flap when the user stands on a zone's edge.
//!
//! The rule ([`Hysteresis`]): a user outside a zone enters it when a fix
//! lies at least `margin_m` inside its polygon, or when `fixes` fixes in a
//! row lie inside at all; a user in a zone leaves it the same way, at least
//! `margin_m` outside or `fixes` fixes in a row outside. A floor changes
//! after `floor_fixes` fixes in a row on the new floor; the zones of the
//! old floor are left first, and a fix that leaves a zone for another
//! reports the exit first. A fix without a position changes nothing.

use crate::map::Zone;

/// The hysteresis of zone and floor changes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hysteresis {
    /// A fix this far inside (outside) a zone's edge enters (leaves) it at
    /// once, metres.
    pub margin_m: f64,
    /// This many fixes in a row inside (outside) enter (leave) it whatever
    /// their distance to the edge.
    pub fixes: u32,
    /// This many fixes in a row on another floor change the floor.
    pub floor_fixes: u32,
}

impl Default for Hysteresis {
    /// 10 cm, or 5 fixes (a third of a second at 15 Hz); 2 fixes for a floor.
    fn default() -> Self {
        Hysteresis {
            margin_m: 0.10,
            fixes: 5,
            floor_fixes: 2,
        }
    }
}

/// A change of a user's floor or zones.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Transition {
    /// The user entered the zone (its ID) of `floor`.
    Enter {
        /// The floor of the zone.
        floor: String,
        /// The zone's ID.
        zone: String,
    },
    /// The user left the zone (its ID) of `floor`.
    Exit {
        /// The floor of the zone.
        floor: String,
        /// The zone's ID.
        zone: String,
    },
    /// The user's floor changed (`from` is `None` for the first floor).
    Floor {
        /// The floor before.
        from: Option<String>,
        /// The floor now.
        to: String,
    },
}

/// The state of one zone for one user: in or not, and the run of fixes
/// that disagree with it.
#[derive(Debug, Clone, PartialEq)]
struct ZoneState {
    id: String,
    inside: bool,
    /// When the user entered (the time of the fix that entered).
    since_ms: u64,
    contrary: u32,
}

/// One user's floor and zones.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Occupancy {
    floor: Option<String>,
    /// A floor other than `floor` seen in the last fixes, and how often in
    /// a row.
    next_floor: Option<(String, u32)>,
    zones: Vec<ZoneState>,
}

impl Occupancy {
    /// A user on no floor, in no zone.
    pub fn new() -> Occupancy {
        Occupancy::default()
    }

    /// The user's floor.
    pub fn floor(&self) -> Option<&str> {
        self.floor.as_deref()
    }

    /// The zones of the user's floor the user is in: their IDs, and when
    /// the user entered each.
    pub fn zones(&self) -> impl Iterator<Item = (&str, u64)> {
        self.zones
            .iter()
            .filter(|z| z.inside)
            .map(|z| (z.id.as_str(), z.since_ms))
    }

    /// Sets the state from a fix at `at_ms` without reporting transitions
    /// (a state learnt rather than watched: a replica that loads a
    /// building late).
    pub fn settle(&mut self, floor: &str, x: f64, y: f64, at_ms: u64, zones: &[Zone]) {
        self.floor = Some(floor.to_string());
        self.next_floor = None;
        self.zones = zones
            .iter()
            .map(|z| ZoneState {
                id: z.id.clone(),
                inside: z.contains(x, y),
                since_ms: at_ms,
                contrary: 0,
            })
            .collect();
    }

    /// Takes a fix on `floor` at `(x, y)`, made at `at_ms`; `zones` are
    /// that floor's. The transitions it makes, in order, are appended to
    /// `out`.
    #[allow(clippy::too_many_arguments)] // a fix's fields, read in one place
    pub fn update(
        &mut self,
        rule: &Hysteresis,
        floor: &str,
        x: f64,
        y: f64,
        at_ms: u64,
        zones: &[Zone],
        out: &mut Vec<Transition>,
    ) {
        if self.floor.as_deref() != Some(floor) {
            let runs = match &mut self.next_floor {
                Some((f, n)) if f == floor => {
                    *n += 1;
                    *n
                }
                _ => {
                    self.next_floor = Some((floor.to_string(), 1));
                    1
                }
            };
            if self.floor.is_some() && runs < rule.floor_fixes.max(1) {
                return;
            }
            if let Some(old) = self.floor.take() {
                for z in self.zones.drain(..).filter(|z| z.inside) {
                    out.push(Transition::Exit {
                        floor: old.clone(),
                        zone: z.id,
                    });
                }
                out.push(Transition::Floor {
                    from: Some(old),
                    to: floor.to_string(),
                });
            } else {
                out.push(Transition::Floor {
                    from: None,
                    to: floor.to_string(),
                });
            }
            self.floor = Some(floor.to_string());
            self.zones.clear();
        }
        self.next_floor = None;
        // Zones of a pushed map may change: follow the floor's list.
        if self.zones.len() != zones.len()
            || self.zones.iter().zip(zones).any(|(s, z)| s.id != z.id)
        {
            let old = std::mem::take(&mut self.zones);
            self.zones = zones
                .iter()
                .map(|z| {
                    old.iter()
                        .find(|s| s.id == z.id)
                        .cloned()
                        .unwrap_or(ZoneState {
                            id: z.id.clone(),
                            inside: false,
                            since_ms: at_ms,
                            contrary: 0,
                        })
                })
                .collect();
            for gone in old.into_iter().filter(|s| s.inside) {
                if !zones.iter().any(|z| z.id == gone.id) {
                    out.push(Transition::Exit {
                        floor: floor.to_string(),
                        zone: gone.id,
                    });
                }
            }
        }
        // A fix that leaves one zone for its neighbour reports the exit
        // first.
        let mut enters = Vec::new();
        for (state, zone) in self.zones.iter_mut().zip(zones) {
            let depth = signed_depth(zone, x, y);
            let agrees = if state.inside {
                depth >= 0.0
            } else {
                depth <= 0.0
            };
            if agrees {
                state.contrary = 0;
                continue;
            }
            state.contrary += 1;
            if depth.abs() >= rule.margin_m || state.contrary >= rule.fixes.max(1) {
                state.inside = !state.inside;
                state.since_ms = at_ms;
                state.contrary = 0;
                let (floor, zone) = (floor.to_string(), zone.id.clone());
                if state.inside {
                    enters.push(Transition::Enter { floor, zone });
                } else {
                    out.push(Transition::Exit { floor, zone });
                }
            }
        }
        out.append(&mut enters);
    }
}

/// How far `(x, y)` lies inside the zone's polygon (negative: outside),
/// metres: the distance to its nearest edge, signed.
pub fn signed_depth(zone: &Zone, x: f64, y: f64) -> f64 {
    let p = &zone.polygon_m;
    let mut nearest = f64::INFINITY;
    for i in 0..p.len() {
        let [ax, ay] = p[i];
        let [bx, by] = p[(i + 1) % p.len()];
        let (dx, dy) = (bx - ax, by - ay);
        let len2 = dx * dx + dy * dy;
        let t = if len2 > 0.0 {
            (((x - ax) * dx + (y - ay) * dy) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let (ex, ey) = (ax + t * dx - x, ay + t * dy - y);
        nearest = nearest.min((ex * ex + ey * ey).sqrt());
    }
    if zone.contains(x, y) {
        nearest
    } else {
        -nearest
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn room() -> Zone {
        Zone {
            id: "r1".into(),
            name: "Room 1".into(),
            polygon_m: vec![[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]],
        }
    }

    #[test]
    fn depth_is_the_signed_distance_to_the_nearest_edge() {
        let z = room();
        assert!((signed_depth(&z, 1.0, 1.5) - 1.0).abs() < 1e-12);
        assert!((signed_depth(&z, -0.5, 1.5) + 0.5).abs() < 1e-12);
        assert!(
            (signed_depth(&z, 5.0, 4.0) + 2f64.sqrt()).abs() < 1e-12,
            "to the corner"
        );
    }

    /// A walk along the edge x = 4 that sways `sway` metres either side of
    /// it every fix, then walks in and out clearly: the events it gives.
    fn walk(sway: f64) -> Vec<Transition> {
        let rule = Hysteresis::default();
        let zones = [room()];
        let mut o = Occupancy::new();
        let mut out = Vec::new();
        o.update(&rule, "1F", 2.0, 1.5, 0, &zones, &mut out);
        for i in 0..200 {
            let side = if i % 2 == 0 { sway } else { -sway };
            o.update(
                &rule,
                "1F",
                4.0 + side,
                0.5 + i as f64 * 0.01,
                0,
                &zones,
                &mut out,
            );
        }
        for i in 0..10 {
            o.update(
                &rule,
                "1F",
                4.5 + 0.1 * f64::from(i),
                2.5,
                0,
                &zones,
                &mut out,
            );
        }
        for i in 0..10 {
            o.update(
                &rule,
                "1F",
                3.5 - 0.1 * f64::from(i),
                2.5,
                0,
                &zones,
                &mut out,
            );
        }
        out
    }

    #[test]
    fn standing_on_the_edge_does_not_flap() {
        let enter = Transition::Enter {
            floor: "1F".into(),
            zone: "r1".into(),
        };
        let exit = Transition::Exit {
            floor: "1F".into(),
            zone: "r1".into(),
        };
        let first = Transition::Floor {
            from: None,
            to: "1F".into(),
        };
        for sway in [0.01, 0.05, 0.09] {
            assert_eq!(
                walk(sway),
                [first.clone(), enter.clone(), exit.clone(), enter.clone()],
                "sway {sway} m"
            );
        }
    }

    #[test]
    fn a_run_of_fixes_just_inside_enters() {
        let rule = Hysteresis::default();
        let zones = [room()];
        let mut o = Occupancy::new();
        let mut out = Vec::new();
        o.update(&rule, "1F", 4.5, 1.5, 0, &zones, &mut out);
        for n in 1..=5 {
            o.update(&rule, "1F", 3.98, 1.5, n, &zones, &mut out);
            assert_eq!(out.len() == 2, n == 5, "after {n} fixes: {out:?}");
        }
        assert_eq!(
            o.zones().collect::<Vec<_>>(),
            [("r1", 5)],
            "entered at the fifth"
        );
    }

    #[test]
    fn a_floor_change_leaves_the_old_floors_zones_first() {
        let rule = Hysteresis::default();
        let zones = [room()];
        let mut o = Occupancy::new();
        let mut out = Vec::new();
        o.update(&rule, "1F", 2.0, 1.5, 0, &zones, &mut out);
        o.update(&rule, "1F", 2.0, 1.5, 0, &zones, &mut out);
        out.clear();
        // One fix on 2F is not enough; the second is.
        o.update(&rule, "2F", 2.0, 1.5, 0, &[], &mut out);
        assert!(out.is_empty(), "{out:?}");
        assert_eq!(o.floor(), Some("1F"));
        o.update(&rule, "2F", 2.0, 1.5, 0, &[], &mut out);
        assert_eq!(
            out,
            [
                Transition::Exit {
                    floor: "1F".into(),
                    zone: "r1".into()
                },
                Transition::Floor {
                    from: Some("1F".into()),
                    to: "2F".into()
                },
            ]
        );
    }

    #[test]
    fn settling_reports_nothing() {
        let mut o = Occupancy::new();
        o.settle("1F", 2.0, 1.5, 9, &[room()]);
        assert_eq!(o.zones().collect::<Vec<_>>(), [("r1", 9)]);
        let mut out = Vec::new();
        o.update(
            &Hysteresis::default(),
            "1F",
            2.1,
            1.5,
            10,
            &[room()],
            &mut out,
        );
        assert!(out.is_empty());
    }
}
