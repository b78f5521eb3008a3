//! The map inspector: what changed between two stored versions of a
//! building's map (`retroloc_proto::map_diff`), and the latest version's
//! warnings: marker IDs too alike to tell apart (`retroloc_core::ids`, as
//! `retroloc ids --check`), and markers no fix has used since the version
//! was pushed (counted by the building's hub from its feed,
//! [`crate::seen`]).

use std::collections::HashSet;
use std::sync::Arc;

use axum::Json;
use axum::extract::rejection::QueryRejection;
use axum::extract::{Path, Query, State};
use retroloc_core::BuildingMap;
use retroloc_core::ids::{DEFAULT_MIN_DISTANCE, check_map, close_pairs};
use retroloc_proto::wire::{ClosePair, GridSummary, MapDiffOut, MapWarnings};
use retroloc_proto::{MapFile, diff_maps, parse_map};
use serde::Deserialize;

use crate::auth::Auth;
use crate::error::{AppError, ErrorBody};
use crate::state::{AppState, ClosePairsCache};
use crate::store::{Role, StoredMap};

fn map_file(building: &str, stored: &StoredMap) -> Result<MapFile, AppError> {
    serde_json::from_str(&stored.body).map_err(|e| {
        AppError::Internal(format!(
            "stored map {} of {building} no longer parses: {e}",
            stored.info.version
        ))
    })
}

/// What changed from map version `from` to version `to` (admin, or a
/// read token of the building): markers added, removed, moved (more than
/// 0.1 mm or 0.01°, with the distance and the angle), given another type
/// or floor; floors, zones and marker types added, removed, changed.
#[utoipa::path(get, path = "/v1/buildings/{building}/maps/{from}/diff/{to}", tag = "maps",
    params(("building" = String, Path, description = "Building ID"),
        ("from" = u64, Path, description = "The older version"), ("to" = u64, Path, description = "The newer version")),
    responses((status = 200, body = MapDiffOut), (status = 403, body = ErrorBody),
        (status = 404, body = ErrorBody, description = "no such building or version (named)")))]
pub async fn diff(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path((building, from, to)): Path<(String, u64, u64)>,
) -> Result<Json<MapDiffOut>, AppError> {
    p.require(&building, Some(Role::Read))?;
    let older = state.store().map_version(building.clone(), from).await?;
    let newer = state.store().map_version(building.clone(), to).await?;
    let (a, b) = (map_file(&building, &older)?, map_file(&building, &newer)?);
    let diff = tokio::task::spawn_blocking(move || diff_maps(&a, &b))
        .await
        .map_err(|e| AppError::Internal(format!("map diff: {e}")))?;
    Ok(Json(MapDiffOut {
        building,
        from,
        to,
        diff,
    }))
}

/// The query of the map warnings.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub struct WarningsQuery {
    /// List the marker-ID pairs closer than this many cells (default 3, as
    /// `retroloc ids --check`).
    pub min_distance: Option<u32>,
}

/// A map's marker-ID pairs closer than a distance, over every grid size.
#[derive(Debug, Clone, PartialEq)]
pub struct MapClosePairs {
    /// Each grid size's IDs and closest pair.
    pub grids: Vec<GridSummary>,
    /// The closest pairs, closest first, at most as many as asked for.
    pub pairs: Vec<ClosePair>,
    /// How many pairs are closer than the distance.
    pub total: usize,
}

/// The pairs of `map`'s IDs (of one grid size) closer than `min_distance`
/// cells in some rotation, at most `max_listed` of them, all counted.
pub fn close_pairs_of(
    map: &BuildingMap,
    min_distance: u32,
    max_listed: usize,
) -> Result<MapClosePairs, retroloc_core::Error> {
    let reports = check_map(map)?;
    let mut pairs = Vec::new();
    let mut total = 0;
    let mut grids = Vec::new();
    for r in &reports {
        grids.push(GridSummary {
            grid: r.grid,
            markers: r.ids.len(),
            min_distance: r.closest.map(|c| c.distance),
            closest_pair: r.closest.map(|c| [c.a, c.b]),
        });
        let close = close_pairs(r.grid, &r.ids, min_distance, max_listed)?;
        total += close.total;
        pairs.extend(close.pairs.into_iter().map(|c| ClosePair {
            grid: r.grid,
            a: c.a,
            b: c.b,
            distance: c.distance,
        }));
    }
    pairs.sort_by_key(|p| p.distance);
    pairs.truncate(max_listed);
    Ok(MapClosePairs {
        grids,
        pairs,
        total,
    })
}

/// The close pairs of a map, computed once per version and distance.
async fn pairs_of(
    hub: &crate::state::BuildingHub,
    map: Arc<BuildingMap>,
    version: u64,
    min_distance: u32,
) -> Result<Arc<ClosePairsCache>, AppError> {
    // Held while computing: requests that come meanwhile wait for this
    // answer instead of computing it again.
    let mut slot = hub.close_pairs.lock().await;
    if let Some(c) = slot
        .as_ref()
        .filter(|c| c.version == version && c.min_distance == min_distance)
    {
        return Ok(Arc::clone(c));
    }
    let computed = tokio::task::spawn_blocking(move || {
        close_pairs_of(&map, min_distance, MapWarnings::MAX_PAIRS).map(|close| ClosePairsCache {
            version,
            min_distance,
            close,
        })
    })
    .await
    .map_err(|e| AppError::Internal(format!("map warnings: {e}")))?
    .map_err(|e| AppError::Internal(format!("map warnings: {e}")))?;
    let computed = Arc::new(computed);
    *slot = Some(Arc::clone(&computed));
    Ok(computed)
}

/// The latest map's warnings (admin, or a read token of the building):
/// its marker-ID pairs closer than `min_distance` cells in some rotation,
/// and its markers that no fix of the building's feed has used since the
/// version was pushed, with how often and when each of the others was.
#[utoipa::path(get, path = "/v1/buildings/{building}/map/warnings", tag = "maps",
    params(("building" = String, Path, description = "Building ID"), WarningsQuery),
    responses((status = 200, body = MapWarnings), (status = 400, body = ErrorBody), (status = 403, body = ErrorBody),
        (status = 404, body = ErrorBody, description = "no such building, or no map yet")))]
pub async fn warnings(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path(building): Path<String>,
    query: Result<Query<WarningsQuery>, QueryRejection>,
) -> Result<Json<MapWarnings>, AppError> {
    p.require(&building, Some(Role::Read))?;
    let Query(q) = query.map_err(|e| AppError::BadRequest(e.body_text()))?;
    let min_distance = q.min_distance.unwrap_or(DEFAULT_MIN_DISTANCE);
    let hub = state.hub(&building).await?;
    // A replica that has just loaded the building takes the others' counts
    // first.
    hub.wait_caught_up().await;
    let Some(stored) = state.store().latest_map(building.clone()).await? else {
        return Err(AppError::NotFound(format!(
            "building \"{building}\" has no map yet"
        )));
    };
    let version = stored.info.version;
    let live = hub.map.borrow().clone();
    let map = match live {
        Some(live) if live.version == version => Arc::clone(&live.map),
        _ => Arc::new(parse_map(&stored.body).map_err(|e| {
            AppError::Internal(format!("stored map of {building} no longer parses: {e}"))
        })?),
    };
    let mut ids: Vec<u64> = map.markers.iter().map(|m| m.id).collect();
    ids.sort_unstable();
    let pairs = pairs_of(&hub, map, version, min_distance).await?;
    let counts = hub.seen.snapshot();
    let (fixes_counted, seen) = if counts.version == version {
        let in_map: HashSet<u64> = ids.iter().copied().collect();
        let seen: Vec<_> = counts
            .markers
            .into_iter()
            .filter(|m| in_map.contains(&m.id))
            .collect();
        (counts.fixes, seen)
    } else {
        (0, Vec::new())
    };
    let seen_ids: HashSet<u64> = seen.iter().map(|m| m.id).collect();
    Ok(Json(MapWarnings {
        building,
        map_version: version,
        min_distance,
        grids: pairs.close.grids.clone(),
        close_pairs: pairs.close.pairs.clone(),
        close_pairs_total: pairs.close.total,
        unseen: ids
            .into_iter()
            .filter(|id| !seen_ids.contains(id))
            .collect(),
        seen,
        fixes_counted,
        counted_since_ms: stored.info.created_ms.max(counts.started_ms),
    }))
}
