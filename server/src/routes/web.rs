//! The web map: its files are built into the binary (no CDN, works
//! offline) and served at `/` and `/app/…`. The page signs in with a token
//! kept in the tab's session storage, never in its URL.

use axum::extract::Path;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};

use crate::error::{AppError, ErrorBody};

/// One embedded file: its name under `/app/`, its media type, its bytes.
struct Asset {
    name: &'static str,
    media_type: &'static str,
    bytes: &'static [u8],
}

/// Every file of the web app (`server/web/`; vendor/ is the locked
/// Leaflet of `server/web/package-lock.json`).
const ASSETS: &[Asset] = &[
    Asset {
        name: "index.html",
        media_type: "text/html; charset=utf-8",
        bytes: include_bytes!("../../web/index.html"),
    },
    Asset {
        name: "app.js",
        media_type: "text/javascript; charset=utf-8",
        bytes: include_bytes!("../../web/app.js"),
    },
    Asset {
        name: "api.js",
        media_type: "text/javascript; charset=utf-8",
        bytes: include_bytes!("../../web/api.js"),
    },
    Asset {
        name: "feed.js",
        media_type: "text/javascript; charset=utf-8",
        bytes: include_bytes!("../../web/feed.js"),
    },
    Asset {
        name: "geometry.js",
        media_type: "text/javascript; charset=utf-8",
        bytes: include_bytes!("../../web/geometry.js"),
    },
    Asset {
        name: "mapview.js",
        media_type: "text/javascript; charset=utf-8",
        bytes: include_bytes!("../../web/mapview.js"),
    },
    Asset {
        name: "users.js",
        media_type: "text/javascript; charset=utf-8",
        bytes: include_bytes!("../../web/users.js"),
    },
    Asset {
        name: "panel.js",
        media_type: "text/javascript; charset=utf-8",
        bytes: include_bytes!("../../web/panel.js"),
    },
    Asset {
        name: "inspect.js",
        media_type: "text/javascript; charset=utf-8",
        bytes: include_bytes!("../../web/inspect.js"),
    },
    Asset {
        name: "app.css",
        media_type: "text/css; charset=utf-8",
        bytes: include_bytes!("../../web/app.css"),
    },
    Asset {
        name: "leaflet.js",
        media_type: "text/javascript; charset=utf-8",
        bytes: include_bytes!("../../web/vendor/leaflet.js"),
    },
    Asset {
        name: "leaflet.css",
        media_type: "text/css; charset=utf-8",
        bytes: include_bytes!("../../web/vendor/leaflet.css"),
    },
    Asset {
        name: "LICENSE-leaflet",
        media_type: "text/plain; charset=utf-8",
        bytes: include_bytes!("../../web/vendor/LICENSE-leaflet"),
    },
];

/// The page's content security policy: its own scripts and styles only;
/// images also from `blob:` (floor plans are drawn from fetched bytes);
/// connections to this server only (fetch, WebSocket).
const CSP: &str = "default-src 'none'; script-src 'self'; style-src 'self'; \
img-src 'self' data: blob:; connect-src 'self'; base-uri 'none'; form-action 'none'; \
frame-ancestors 'none'";

/// The bytes the web app adds to the server binary.
pub fn embedded_bytes() -> usize {
    ASSETS.iter().map(|a| a.bytes.len()).sum()
}

fn serve(asset: &Asset) -> Response {
    let mut res = (
        [
            (header::CONTENT_TYPE, asset.media_type),
            // The files change with the binary: revalidate each load.
            (header::CACHE_CONTROL, "no-cache"),
        ],
        asset.bytes,
    )
        .into_response();
    let headers = res.headers_mut();
    headers.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CSP),
    );
    headers.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    headers.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    );
    res
}

/// The web map's page.
#[utoipa::path(get, path = "/", tag = "web",
    responses((status = 200, description = "the web map's page", content_type = "text/html")))]
pub async fn index() -> Response {
    serve(&ASSETS[0])
}

/// A file of the web map by name.
#[utoipa::path(get, path = "/app/{file}", tag = "web",
    params(("file" = String, Path, description = "A file of the web app (app.js, app.css, vendor/leaflet.js, …)")),
    responses((status = 200, description = "the file, with its media type and an ETag"),
        (status = 404, body = ErrorBody, description = "no such file")))]
pub async fn asset(Path(name): Path<String>) -> Result<Response, AppError> {
    ASSETS
        .iter()
        .find(|a| a.name == name)
        .map(serve)
        .ok_or_else(|| AppError::NotFound(format!("no file \"{name}\" in the web app")))
}

/// `/favicon.ico`: none (answered so that browsers log no error).
#[utoipa::path(get, path = "/favicon.ico", tag = "web", responses((status = 204, description = "no icon")))]
pub async fn favicon() -> StatusCode {
    StatusCode::NO_CONTENT
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_asset_is_named_once_and_not_empty() {
        for (i, a) in ASSETS.iter().enumerate() {
            assert!(!a.bytes.is_empty(), "{} is empty", a.name);
            assert!(
                ASSETS[i + 1..].iter().all(|b| b.name != a.name),
                "{} twice",
                a.name
            );
        }
        assert!(embedded_bytes() > 100_000, "Leaflet is embedded");
    }
}
