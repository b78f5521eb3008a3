//! Authentication and authorization: the admin token (configuration), and
//! building-scoped tokens (roles `submit`, `read`) stored as SHA-256
//! hashes. A token travels as `Authorization: Bearer`, or — for browsers
//! opening a WebSocket — as the `token` query parameter or a
//! `bearer.<token>` entry of `Sec-WebSocket-Protocol`.

use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use axum::http::{HeaderMap, header};
use sha2::{Digest, Sha256};

use crate::error::AppError;
use crate::state::AppState;
use crate::store::Role;

/// Prefix of a token carried in `Sec-WebSocket-Protocol`.
pub const PROTOCOL_TOKEN_PREFIX: &str = "bearer.";

/// Who is calling.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Principal {
    /// The administrator: everything.
    Admin,
    /// A building-scoped token.
    Building {
        /// The building it is valid for.
        building: String,
        /// What it may do there.
        role: Role,
        /// The token's public ID.
        token_id: String,
    },
}

impl Principal {
    /// Refuses everyone but the administrator.
    pub fn require_admin(&self) -> Result<(), AppError> {
        match self {
            Principal::Admin => Ok(()),
            Principal::Building { .. } => Err(AppError::Forbidden(
                "this needs the admin token; a building token cannot manage buildings, maps or tokens".into(),
            )),
        }
    }

    /// Refuses unless the caller is the administrator or holds a token of
    /// `building` with `role` (`None`: any role).
    pub fn require(&self, building: &str, role: Option<Role>) -> Result<(), AppError> {
        match self {
            Principal::Admin => Ok(()),
            Principal::Building {
                building: b,
                role: r,
                ..
            } => {
                if b != building {
                    return Err(AppError::Forbidden(format!(
                        "the token is for another building, not \"{building}\""
                    )));
                }
                match role {
                    Some(need) if need != *r => Err(AppError::Forbidden(format!(
                        "a \"{}\" token cannot do this; it needs a \"{}\" token",
                        r.as_str(),
                        need.as_str()
                    ))),
                    _ => Ok(()),
                }
            }
        }
    }
}

/// SHA-256 of a secret, hex.
pub fn hash_token(secret: &str) -> String {
    hex::encode(Sha256::digest(secret.as_bytes()))
}

/// A new random secret (`rlt_` + 64 hex digits) and a public ID
/// (`tok_` + 16 hex digits).
pub fn new_token() -> Result<(String, String), AppError> {
    let mut secret = [0u8; 32];
    let mut id = [0u8; 8];
    getrandom::fill(&mut secret).map_err(|e| AppError::Internal(format!("random: {e}")))?;
    getrandom::fill(&mut id).map_err(|e| AppError::Internal(format!("random: {e}")))?;
    Ok((
        format!("rlt_{}", hex::encode(secret)),
        format!("tok_{}", hex::encode(id)),
    ))
}

/// Compares two equal-length strings in time independent of where they
/// differ.
fn same(a: &str, b: &str) -> bool {
    a.len() == b.len()
        && a.bytes()
            .zip(b.bytes())
            .fold(0u8, |acc, (x, y)| acc | (x ^ y))
            == 0
}

/// The token of a request, from the header, the query or the WebSocket
/// protocol list, in that order.
pub fn token_of(headers: &HeaderMap, query: Option<&str>) -> Option<String> {
    if let Some(v) = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
    {
        let v = v.trim();
        if let Some(t) = v
            .strip_prefix("Bearer ")
            .or_else(|| v.strip_prefix("bearer "))
        {
            return Some(t.trim().to_string());
        }
    }
    if let Some(q) = query {
        for pair in q.split('&') {
            if let Some(t) = pair.strip_prefix("token=") {
                return Some(t.to_string());
            }
        }
    }
    let protocols = headers.get(header::SEC_WEBSOCKET_PROTOCOL)?.to_str().ok()?;
    protocols
        .split(',')
        .map(str::trim)
        .find_map(|p| p.strip_prefix(PROTOCOL_TOKEN_PREFIX))
        .map(str::to_string)
}

/// Resolves a secret to its principal.
pub async fn authenticate(state: &AppState, secret: &str) -> Result<Principal, AppError> {
    let hash = hash_token(secret);
    if let Some(admin) = state.admin_hash() {
        if same(&hash, admin) {
            return Ok(Principal::Admin);
        }
    }
    match state.store().token_by_hash(hash).await? {
        Some(t) => Ok(Principal::Building {
            building: t.building,
            role: t.role,
            token_id: t.id,
        }),
        None => Err(AppError::Unauthorized("unknown token".into())),
    }
}

/// Extractor: the authenticated caller (401 without a valid token; 429
/// when a building token is over its requests per second).
#[derive(Debug, Clone)]
pub struct Auth(pub Principal);

impl FromRequestParts<AppState> for Auth {
    type Rejection = AppError;

    async fn from_request_parts(
        parts: &mut Parts,
        state: &AppState,
    ) -> Result<Self, Self::Rejection> {
        let Some(secret) = token_of(&parts.headers, parts.uri.query()) else {
            return Err(AppError::Unauthorized(
                "no token: send `Authorization: Bearer <token>` (WebSocket: `?token=` or `Sec-WebSocket-Protocol: bearer.<token>`)"
                    .into(),
            ));
        };
        let principal = authenticate(state, &secret).await?;
        state.requests().allow(&principal)?;
        Ok(Auth(principal))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::HeaderValue;

    #[test]
    fn token_sources() {
        let mut h = HeaderMap::new();
        assert_eq!(token_of(&h, Some("a=1&token=xyz")), Some("xyz".into()));
        h.insert(
            header::SEC_WEBSOCKET_PROTOCOL,
            HeaderValue::from_static("retroloc.v1, bearer.abc"),
        );
        assert_eq!(token_of(&h, None), Some("abc".into()));
        h.insert(
            header::AUTHORIZATION,
            HeaderValue::from_static("Bearer def"),
        );
        assert_eq!(token_of(&h, Some("token=xyz")), Some("def".into()));
    }

    #[test]
    fn roles_and_buildings() {
        let p = Principal::Building {
            building: "a".into(),
            role: Role::Read,
            token_id: "t".into(),
        };
        assert!(p.require("a", Some(Role::Read)).is_ok());
        assert!(p.require("a", None).is_ok());
        assert!(p.require("a", Some(Role::Submit)).is_err());
        assert!(p.require("b", Some(Role::Read)).is_err());
        assert!(p.require_admin().is_err());
        assert!(Principal::Admin.require("b", Some(Role::Submit)).is_ok());
    }
}
