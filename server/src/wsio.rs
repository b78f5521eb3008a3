//! Small helpers shared by the WebSocket tasks: send a [`ServerMessage`] as a
//! text message, close with a code and a reason (cut to the 123 bytes a
//! close frame allows), after sending the full reason as an error message.

use axum::extract::ws::{CloseFrame, Message, Utf8Bytes};
use futures_util::{Sink, SinkExt};
use tokio::sync::watch;

use retroloc_proto::wire::ServerMessage;

/// Close codes the server uses (RFC 6455 §7.4.1).
pub mod code {
    /// Normal closure.
    pub const NORMAL: u16 = 1000;
    /// The server is going away (shutdown).
    pub const GOING_AWAY: u16 = 1001;
    /// A message that breaks the protocol (hello missing, twice).
    pub const PROTOCOL: u16 = 1002;
    /// A message whose content is malformed.
    pub const INVALID: u16 = 1007;
    /// A policy refusal (auth, rate limit, building deleted).
    pub const POLICY: u16 = 1008;
    /// A message larger than the server takes.
    pub const TOO_BIG: u16 = 1009;
    /// A fault of the server.
    pub const INTERNAL: u16 = 1011;
    /// The server cannot do it now (its store is away): try again later.
    pub const TRY_AGAIN: u16 = 1013;
}

/// The close a failed read deserves: 1009 for a message over the size
/// limit, 1007 for a text message that is not UTF-8, 1002 for any other
/// breach of RFC 6455 (an unmasked frame, a reserved opcode); 1000 (no
/// close frame sent) when the connection itself is gone.
pub fn read_fault(e: impl Into<axum::Error>) -> (u16, String) {
    use tungstenite::Error as WsError;
    let e: axum::Error = e.into();
    match e.into_inner().downcast::<WsError>() {
        Ok(e) => match *e {
            WsError::Capacity(c) => (code::TOO_BIG, format!("message too big: {c}")),
            WsError::Utf8(_) => (
                code::INVALID,
                "a text message that is not valid UTF-8".into(),
            ),
            // A peer gone without a close is gone, not at fault.
            WsError::Protocol(tungstenite::error::ProtocolError::ResetWithoutClosingHandshake) => {
                (code::NORMAL, "connection lost".into())
            }
            WsError::Protocol(p) => (code::PROTOCOL, format!("protocol violation: {p}")),
            WsError::ConnectionClosed | WsError::AlreadyClosed | WsError::Io(_) => {
                (code::NORMAL, "connection lost".into())
            }
            other => (code::PROTOCOL, other.to_string()),
        },
        Err(other) => (code::PROTOCOL, other.to_string()),
    }
}

/// How long a connection closed for a fault is held open after its close
/// frame, so that the client reads the frame before the socket goes.
pub const LINGER: std::time::Duration = std::time::Duration::from_secs(1);

/// After a close frame: reads and drops what the client still sends until
/// it answers the close or leaves, at most [`LINGER`]. Dropping a socket
/// with unread bytes (the rest of an oversized message) resets the
/// connection, and a reset discards the close frame on the client's side
/// before it is read.
pub async fn linger<R, E>(stream: &mut R)
where
    R: futures_util::Stream<Item = Result<Message, E>> + Unpin,
{
    use futures_util::StreamExt;
    let deadline = tokio::time::Instant::now() + LINGER;
    loop {
        match tokio::time::timeout_at(deadline, stream.next()).await {
            Err(_) | Ok(Some(Ok(Message::Close(_)))) => return,
            // A reader stopped by the fault (the socket may still hold
            // unread bytes): hold it for the while.
            Ok(None | Some(Err(_))) => {
                tokio::time::sleep_until(deadline).await;
                return;
            }
            Ok(Some(Ok(_))) => {}
        }
    }
}

/// Resolves once the flag is (or already was) set; never if its sender
/// is gone.
pub async fn until_set(rx: &mut watch::Receiver<bool>) {
    if rx.wait_for(|&v| v).await.map(|_| ()).is_err() {
        std::future::pending::<()>().await;
    }
}

/// Sends one message; `false` if the peer is gone.
pub async fn send<W>(sink: &mut W, msg: &ServerMessage) -> bool
where
    W: Sink<Message> + Unpin,
{
    let Ok(text) = serde_json::to_string(msg) else {
        return false;
    };
    sink.send(Message::Text(Utf8Bytes::from(text)))
        .await
        .is_ok()
}

/// Queues one message without flushing it (the next [`send`] or
/// `SinkExt::flush` writes it out with the others); `false` if the peer is
/// gone. Many small messages then share one write to the socket.
pub async fn queue<W>(sink: &mut W, msg: &ServerMessage) -> bool
where
    W: Sink<Message> + Unpin,
{
    let Ok(text) = serde_json::to_string(msg) else {
        return false;
    };
    sink.feed(Message::Text(Utf8Bytes::from(text)))
        .await
        .is_ok()
}

/// Cuts `s` to at most `max` bytes on a character boundary.
fn cut(s: &str, max: usize) -> &str {
    if s.len() <= max {
        return s;
    }
    let mut end = max;
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    &s[..end]
}

/// Sends the reason in full as an error message (not for normal and
/// going-away closes), then a close frame with the reason cut to fit.
pub async fn close<W>(sink: &mut W, code: u16, reason: &str)
where
    W: Sink<Message> + Unpin,
{
    if code != code::NORMAL && code != code::GOING_AWAY {
        let _ = send(
            sink,
            &ServerMessage::Error {
                message: reason.to_string(),
            },
        )
        .await;
        crate::metrics::global().error(match code {
            code::PROTOCOL => "ws_protocol",
            code::INVALID => "ws_invalid",
            code::POLICY => "ws_policy",
            code::TOO_BIG => "ws_too_big",
            _ => "ws_internal",
        });
    }
    let frame = CloseFrame {
        code,
        reason: Utf8Bytes::from(cut(reason, 123).to_string()),
    };
    let _ = sink.send(Message::Close(Some(frame))).await;
    let _ = sink.close().await;
}

#[cfg(test)]
mod tests {
    #[test]
    fn cut_respects_char_boundaries() {
        assert_eq!(super::cut("héllo", 2), "h");
        assert_eq!(super::cut("abc", 5), "abc");
    }
}
