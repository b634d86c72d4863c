//! Every error answer of the API is one [`ApiError`]: a 4xx status and
//! `{"error": "...", "field": "..."}`. Request bodies are read through
//! [`ApiJson`], whose every rejection is an `ApiError` too.

use axum::Json;
use axum::extract::{FromRequest, Request};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use bytes::Bytes;
use serde::de::DeserializeOwned;
use serde_json::{Value, json};

use crate::scene::SceneError;
use crate::serve::command::{RunnerGone, SimError};
use crate::sim::ParamError;

/// Every error answer of the API: a status and `{"error", "field"?}`.
#[derive(Debug, Clone, PartialEq)]
pub struct ApiError {
    pub status: StatusCode,
    pub message: String,
    /// The offending field's path, when there is one.
    pub field: Option<String>,
}

impl ApiError {
    pub fn new(status: StatusCode, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
            field: None,
        }
    }

    pub fn field(status: StatusCode, field: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
            field: Some(field.into()),
        }
    }

    pub fn invalid(field: impl Into<String>, reason: impl std::fmt::Display) -> Self {
        let field = field.into();
        Self::field(
            StatusCode::UNPROCESSABLE_ENTITY,
            field.clone(),
            format!("{field}: {reason}"),
        )
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let mut body = json!({ "error": self.message });
        if let Some(f) = self.field {
            body["field"] = Value::String(f);
        }
        (self.status, Json(body)).into_response()
    }
}

impl From<RunnerGone> for ApiError {
    fn from(e: RunnerGone) -> Self {
        Self::new(StatusCode::SERVICE_UNAVAILABLE, e.to_string())
    }
}

impl From<ParamError> for ApiError {
    fn from(e: ParamError) -> Self {
        Self::field(StatusCode::UNPROCESSABLE_ENTITY, e.field, e.to_string())
    }
}

impl From<SceneError> for ApiError {
    fn from(e: SceneError) -> Self {
        Self::field(StatusCode::UNPROCESSABLE_ENTITY, e.field.clone(), e.to_string())
    }
}

impl From<SimError> for ApiError {
    fn from(e: SimError) -> Self {
        let status = match e {
            SimError::Sink(_) => StatusCode::INTERNAL_SERVER_ERROR,
            _ => StatusCode::CONFLICT,
        };
        Self::new(status, e.to_string())
    }
}

/// Turns error answers that are not JSON yet (the body limit's 413, a 405
/// for a wrong method) into the API's error shape.
pub(super) async fn json_errors(resp: Response) -> Response {
    let status = resp.status();
    let is_json = resp
        .headers()
        .get(header::CONTENT_TYPE)
        .is_some_and(|v| v.as_bytes().starts_with(b"application/json"));
    if !(status.is_client_error() || status.is_server_error()) || is_json {
        return resp;
    }
    let (parts, body) = resp.into_parts();
    let text = axum::body::to_bytes(body, 4096)
        .await
        .map(|b| String::from_utf8_lossy(&b).trim().to_string())
        .unwrap_or_default();
    let message = if text.is_empty() {
        status.canonical_reason().unwrap_or("error").to_lowercase()
    } else {
        text
    };
    let mut out = ApiError::new(status, message).into_response();
    if let Some(allow) = parts.headers.get(header::ALLOW) {
        out.headers_mut().insert(header::ALLOW, allow.clone());
    }
    out
}

/// A JSON body whose every rejection is an `ApiError`: too large 413, not
/// JSON 415/400, a value of the wrong kind or range 422 naming its path.
pub(super) struct ApiJson<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequest<S> for ApiJson<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        if let Some(ct) = req.headers().get(header::CONTENT_TYPE) {
            let ct = ct.to_str().unwrap_or("");
            if !(ct.starts_with("application/json") || ct.contains("+json")) {
                return Err(ApiError::new(
                    StatusCode::UNSUPPORTED_MEDIA_TYPE,
                    format!("expected content-type application/json (got {ct:?})"),
                ));
            }
        }
        let bytes = Bytes::from_request(req, state)
            .await
            .map_err(|rej| ApiError::new(rej.status(), rej.body_text()))?;
        let de = &mut serde_json::Deserializer::from_slice(&bytes);
        let value = serde_path_to_error::deserialize(&mut *de).map_err(json_error)?;
        de.end()
            .map_err(|e| ApiError::new(StatusCode::BAD_REQUEST, format!("invalid JSON: {e}")))?;
        Ok(ApiJson(value))
    }
}

/// Malformed JSON is a 400; a well-formed body with a bad value (wrong type,
/// unknown field, a number beyond f64) is a 422 naming the field's path.
fn json_error(e: serde_path_to_error::Error<serde_json::Error>) -> ApiError {
    use serde_json::error::Category;
    let path = e.path().to_string();
    let path = if path == "." { "(root)".to_string() } else { path };
    let inner = e.into_inner();
    let msg = inner.to_string();
    match inner.classify() {
        Category::Data => ApiError::invalid(path, msg),
        Category::Syntax if msg.contains("number out of range") => {
            ApiError::invalid(path, format!("must be a finite number ({msg})"))
        }
        _ => ApiError::new(StatusCode::BAD_REQUEST, format!("invalid JSON: {msg}")),
    }
}
