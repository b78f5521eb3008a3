//! A floor's coverage for the web map: at each point of a grid over the
//! floor, how many of the latest map's markers the building's camera reads
//! there at the worst of the wearer's heights and tilts
//! (`retroloc_core::coverage`, as `retroloc coverage`). The grid is
//! computed off the async threads, one at a time in the process (it can
//! take seconds on a large floor, and the solves keep the other cores),
//! and kept per building for the last map version, camera and viewing
//! asked for (a request that times out meanwhile leaves it there for the
//! next).

use std::sync::Arc;

use axum::Json;
use axum::extract::rejection::QueryRejection;
use axum::extract::{Path, Query, State};
use retroloc_core::coverage::{Viewing, floor_coverage, grid_size, marker_extent};
use retroloc_core::{BuildingMap, CameraModel};
use retroloc_proto::wire::FloorCoverage;
use serde::Deserialize;
use tokio::sync::Semaphore;

use crate::auth::Auth;
use crate::error::{AppError, ErrorBody};
use crate::state::{AppState, BuildingHub};
use crate::store::Role;

/// One coverage grid is computed at a time in the whole process.
static COMPUTING: Semaphore = Semaphore::const_new(1);

/// The margin around a floor's markers that the grid covers, metres.
const MARGIN_M: f64 = 1.0;

/// The query of a floor's coverage.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub struct CoverageQuery {
    /// Grid step, metres (default 0.25). A floor that would need more than
    /// 40,000 points at it is answered at the finest step that fits (the
    /// answer's `step_m`).
    #[param(minimum = 0.01, maximum = 5.0)]
    pub step_m: Option<f64>,
    /// The lowest and highest camera height above the floor, metres, as
    /// two numbers (`1.2,1.9`, in either order; default `1.2,1.9`).
    #[param(pattern = r"^[0-9]{1,2}(\.[0-9]{1,3})?,[0-9]{1,2}(\.[0-9]{1,3})?$")]
    pub heights_m: Option<String>,
    /// Largest tilt of the camera from straight up, degrees (default 25).
    #[param(minimum = 0.0, maximum = 80.0)]
    pub tilt_deg: Option<f64>,
}

impl CoverageQuery {
    /// The viewing and step asked for, or what is wrong with them.
    fn checked(&self) -> Result<(Viewing, f64), AppError> {
        let step = self.step_m.unwrap_or(FloorCoverage::DEFAULT_STEP_M);
        if !(0.01..=5.0).contains(&step) {
            return Err(AppError::BadRequest(format!(
                "step_m must lie between 0.01 and 5 metres, not {step}"
            )));
        }
        let heights = match &self.heights_m {
            None => FloorCoverage::DEFAULT_HEIGHTS_M,
            Some(text) => {
                let parsed: Option<Vec<f64>> =
                    text.split(',').map(|v| v.trim().parse().ok()).collect();
                match parsed.as_deref() {
                    Some(&[a, b]) if [a, b].iter().all(|h| (0.0..100.0).contains(h)) => {
                        [a.min(b), a.max(b)]
                    }
                    _ => {
                        return Err(AppError::BadRequest(format!(
                            "heights_m takes two camera heights in metres, 0 to 100, as \
                             low,high (1.2,1.9), not {text:?}"
                        )));
                    }
                }
            }
        };
        let tilt = self.tilt_deg.unwrap_or(FloorCoverage::DEFAULT_TILT_DEG);
        if !(0.0..=80.0).contains(&tilt) {
            return Err(AppError::BadRequest(format!(
                "tilt_deg must lie between 0 and 80, not {tilt}"
            )));
        }
        Ok((
            Viewing {
                heights_m: heights,
                max_tilt_deg: tilt,
            },
            step,
        ))
    }
}

/// The coverage a hub keeps: the answer and the camera it was computed
/// with.
#[derive(Debug)]
pub struct CoverageCache {
    /// The step asked for (the answer's may be coarser, to fit).
    pub asked_step_m: f64,
    /// The camera of the building when it was computed.
    pub camera: Arc<CameraModel>,
    /// The answer.
    pub coverage: Arc<FloorCoverage>,
}

impl CoverageCache {
    fn answers(
        &self,
        camera: &Arc<CameraModel>,
        version: u64,
        floor: &str,
        viewing: &Viewing,
        step: f64,
    ) -> bool {
        let c = &self.coverage;
        Arc::ptr_eq(&self.camera, camera)
            && c.map_version == version
            && c.floor == floor
            && c.heights_m == viewing.heights_m
            && c.tilt_deg == viewing.max_tilt_deg
            && self.asked_step_m == step
    }
}

/// Grid points over `area` at `step`.
fn grid_points(area: [f64; 4], step: f64) -> usize {
    let (columns, rows) = grid_size(area, step);
    columns * rows
}

/// `step`, or the finest step (in whole centimetres) at which `area`
/// holds at most [`FloorCoverage::MAX_POINTS`] grid points.
fn step_that_fits(area: [f64; 4], step: f64) -> f64 {
    if grid_points(area, step) <= FloorCoverage::MAX_POINTS {
        return step;
    }
    let least =
        ((area[2] - area[0]) * (area[3] - area[1]) / FloorCoverage::MAX_POINTS as f64).sqrt();
    let mut fit = (least * 100.0).ceil() / 100.0;
    while grid_points(area, fit) > FloorCoverage::MAX_POINTS {
        fit += 0.01;
    }
    fit.max(step)
}

/// The coverage grid of floor `floor_index` of `map`, or why it is not
/// drawn.
fn compute(
    building: &str,
    map: &BuildingMap,
    version: u64,
    camera: &CameraModel,
    floor_index: usize,
    viewing: Viewing,
    step: f64,
) -> Result<FloorCoverage, AppError> {
    let floor = &map.floors[floor_index];
    let area = marker_extent(map, floor_index, MARGIN_M).ok_or_else(|| {
        AppError::NotFound(format!(
            "floor \"{}\" of building \"{building}\" has no markers",
            floor.id
        ))
    })?;
    let step = step_that_fits(area, step);
    let c = floor_coverage(map, camera, floor_index, &viewing, area, step);
    Ok(FloorCoverage {
        building: building.to_string(),
        map_version: version,
        floor: floor.id.clone(),
        heights_m: viewing.heights_m,
        tilt_deg: viewing.max_tilt_deg,
        area_m: c.area_m,
        step_m: c.step_m,
        columns: c.columns,
        rows: c.rows,
        share_at_least: [1, 2, 3].map(|k| c.share_at_least(k)),
        counts: c.counts,
    })
}

/// The coverage of one floor, from the hub's cache or computed.
async fn coverage_of(
    hub: &BuildingHub,
    building: &str,
    floor: &str,
    viewing: Viewing,
    step: f64,
) -> Result<Arc<FloorCoverage>, AppError> {
    let camera = hub.default_camera().ok_or_else(|| {
        AppError::Conflict(format!(
            "building \"{building}\" has no camera: PUT /v1/buildings/{building}/camera"
        ))
    })?;
    let Some(live) = hub.map.borrow().clone() else {
        return Err(AppError::NotFound(format!(
            "building \"{building}\" has no map yet"
        )));
    };
    let floor_index = live
        .map
        .floors
        .iter()
        .position(|f| f.id == floor)
        .ok_or_else(|| {
            AppError::NotFound(format!(
                "map version {} of building \"{building}\" has no floor \"{floor}\"",
                live.version
            ))
        })?;
    // Held while computing: a request for the same grid that comes
    // meanwhile waits for this answer instead of computing it again.
    let mut slot = hub.coverage.lock().await;
    if let Some(c) = slot
        .as_ref()
        .filter(|c| c.answers(&camera, live.version, floor, &viewing, step))
    {
        return Ok(Arc::clone(&c.coverage));
    }
    let _turn = COMPUTING
        .acquire()
        .await
        .map_err(|e| AppError::Internal(format!("coverage: {e}")))?;
    let (map, version, building_id, model) = (
        Arc::clone(&live.map),
        live.version,
        building.to_string(),
        Arc::clone(&camera),
    );
    let coverage = tokio::task::spawn_blocking(move || {
        compute(
            &building_id,
            &map,
            version,
            &model,
            floor_index,
            viewing,
            step,
        )
    })
    .await
    .map_err(|e| AppError::Internal(format!("coverage: {e}")))??;
    let coverage = Arc::new(coverage);
    *slot = Some(CoverageCache {
        asked_step_m: step,
        camera,
        coverage: Arc::clone(&coverage),
    });
    Ok(coverage)
}

/// A floor's coverage by the latest map's markers, seen by the building's
/// camera (admin, or a read token of the building): at each point of a
/// grid over the floor's markers grown by 1 m, the markers read at the
/// worst of the heights and tilts asked for.
#[utoipa::path(get, path = "/v1/buildings/{building}/floors/{floor}/coverage", tag = "maps",
    params(("building" = String, Path, description = "Building ID"),
        ("floor" = String, Path, description = "Floor ID"), CoverageQuery),
    responses((status = 200, body = FloorCoverage), (status = 400, body = ErrorBody), (status = 403, body = ErrorBody),
        (status = 404, body = ErrorBody, description = "no such building, no map yet, no such floor, or no markers on it"),
        (status = 409, body = ErrorBody, description = "the building has no camera")))]
pub async fn coverage(
    State(state): State<AppState>,
    Auth(p): Auth,
    Path((building, floor)): Path<(String, String)>,
    query: Result<Query<CoverageQuery>, QueryRejection>,
) -> Result<Json<FloorCoverage>, AppError> {
    p.require(&building, Some(Role::Read))?;
    let Query(q) = query.map_err(|e| AppError::BadRequest(e.body_text()))?;
    let (viewing, step) = q.checked()?;
    let hub = state.hub(&building).await?;
    // On its own task: a request that times out while the grid is computed
    // still leaves it in the hub for the next one.
    let coverage =
        tokio::spawn(async move { coverage_of(&hub, &building, &floor, viewing, step).await })
            .await
            .map_err(|e| AppError::Internal(format!("coverage: {e}")))??;
    Ok(Json(coverage.as_ref().clone()))
}
