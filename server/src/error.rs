//! The one error type of the HTTP API: [`AppError`] names the client's
//! fault for 4xx and hides the internals (logged once, here) for 5xx.

use axum::Json;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
pub use retroloc_proto::wire::ErrorBody;
use retroloc_proto::wire::ErrorKind;

use crate::store::StoreError;

/// Everything a handler can answer instead of success.
#[derive(Debug, thiserror::Error)]
pub enum AppError {
    /// The request is malformed (bad JSON, bad query); the message names the
    /// place.
    #[error("{0}")]
    BadRequest(String),
    /// No credentials, or credentials the server does not know.
    #[error("{0}")]
    Unauthorized(String),
    /// Valid credentials that do not allow this (other building, role).
    #[error("{0}")]
    Forbidden(String),
    /// The named resource does not exist.
    #[error("{0}")]
    NotFound(String),
    /// The resource exists already.
    #[error("{0}")]
    Conflict(String),
    /// Well-formed but invalid content (a map that breaks a rule); the
    /// message names the place.
    #[error("{0}")]
    Unprocessable(String),
    /// The body is larger than allowed.
    #[error("{0}")]
    PayloadTooLarge(String),
    /// A body of a content type the route does not take.
    #[error("{0}")]
    UnsupportedMediaType(String),
    /// The server is saturated: retry later.
    #[error("{0}")]
    Unavailable(String),
    /// The caller is over one of its limits (requests per second,
    /// connections per token): retry after the given wait.
    #[error("{message}")]
    TooManyRequests {
        /// Which limit, and what it is.
        message: String,
        /// Seconds to wait (the `Retry-After` header).
        retry_after_s: u64,
    },
    /// A fault of the server: logged, never shown.
    #[error("internal error: {0}")]
    Internal(String),
}

impl AppError {
    /// The HTTP status of the error.
    pub fn status(&self) -> StatusCode {
        match self {
            AppError::BadRequest(_) => StatusCode::BAD_REQUEST,
            AppError::Unauthorized(_) => StatusCode::UNAUTHORIZED,
            AppError::Forbidden(_) => StatusCode::FORBIDDEN,
            AppError::NotFound(_) => StatusCode::NOT_FOUND,
            AppError::Conflict(_) => StatusCode::CONFLICT,
            AppError::Unprocessable(_) => StatusCode::UNPROCESSABLE_ENTITY,
            AppError::PayloadTooLarge(_) => StatusCode::PAYLOAD_TOO_LARGE,
            AppError::UnsupportedMediaType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            AppError::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
            AppError::TooManyRequests { .. } => StatusCode::TOO_MANY_REQUESTS,
            AppError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    /// The machine-readable kind (`bad_request`), also the metrics label
    /// of errors by kind.
    pub fn kind(&self) -> ErrorKind {
        match self {
            AppError::BadRequest(_) => ErrorKind::BadRequest,
            AppError::Unauthorized(_) => ErrorKind::Unauthorized,
            AppError::Forbidden(_) => ErrorKind::Forbidden,
            AppError::NotFound(_) => ErrorKind::NotFound,
            AppError::Conflict(_) => ErrorKind::Conflict,
            AppError::Unprocessable(_) => ErrorKind::Unprocessable,
            AppError::PayloadTooLarge(_) => ErrorKind::PayloadTooLarge,
            AppError::UnsupportedMediaType(_) => ErrorKind::UnsupportedMediaType,
            AppError::Unavailable(_) => ErrorKind::Unavailable,
            AppError::TooManyRequests { .. } => ErrorKind::TooManyRequests,
            AppError::Internal(_) => ErrorKind::Internal,
        }
    }
}

impl IntoResponse for AppError {
    fn into_response(self) -> Response {
        crate::metrics::global().error(self.kind().as_str());
        let message = match &self {
            AppError::Internal(detail) => {
                tracing::error!(error = %detail, "internal error");
                "internal server error".to_string()
            }
            other => other.to_string(),
        };
        let body = ErrorBody {
            error: self.kind(),
            message,
        };
        let mut response = (self.status(), Json(body)).into_response();
        if let AppError::TooManyRequests { retry_after_s, .. } = &self {
            response.headers_mut().insert(
                axum::http::header::RETRY_AFTER,
                axum::http::HeaderValue::from(*retry_after_s),
            );
        }
        response
    }
}

impl From<StoreError> for AppError {
    fn from(e: StoreError) -> Self {
        match e {
            StoreError::NotFound(m) => AppError::NotFound(m),
            StoreError::Conflict(m) => AppError::Conflict(m),
            StoreError::Backend(m) => AppError::Internal(format!("store: {m}")),
            StoreError::Unavailable(m) => AppError::Unavailable(format!("store: {m}")),
        }
    }
}

/// Middleware: rewrites the error answers that did not come from an
/// [`AppError`] (body limit, timeout, extractor rejections, unknown route)
/// into the same JSON [`ErrorBody`].
pub async fn json_errors(res: Response) -> Response {
    let status = res.status();
    let is_json = res
        .headers()
        .get(axum::http::header::CONTENT_TYPE)
        .is_some_and(|v| v.as_bytes().starts_with(b"application/json"));
    if !(status.is_client_error() || status.is_server_error()) || is_json {
        return res;
    }
    let text = axum::body::to_bytes(res.into_body(), 16 << 10)
        .await
        .map(|b| String::from_utf8_lossy(&b).trim().to_string())
        .unwrap_or_default();
    let message = if text.is_empty() {
        status.canonical_reason().unwrap_or("error").to_lowercase()
    } else {
        text
    };
    let error = ErrorKind::of_status(status.as_u16());
    crate::metrics::global().error(error.as_str());
    let message = if status.is_server_error() {
        "internal server error".to_string()
    } else {
        message
    };
    (status, Json(ErrorBody { error, message })).into_response()
}

/// Parses a JSON body as [`retroloc_proto::wire::http::parse_json`] does,
/// naming the offending place (`body.detections[2].corners_px: invalid
/// length 3`), as a `400`.
pub fn parse_json<T: serde::de::DeserializeOwned>(what: &str, body: &[u8]) -> Result<T, AppError> {
    retroloc_proto::wire::http::parse_json(what, body).map_err(AppError::BadRequest)
}
