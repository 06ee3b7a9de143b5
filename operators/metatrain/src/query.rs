//! One query, one message back: how the coordinator sends a task and a worker fetches the
//! weights. Blocking congestion control (a weight blob must never be dropped), the first reply
//! only, and every failure as a text that says where.

use std::time::Duration;

use arrow_buffer::Buffer;
use gasflow_schemas::Message;
use zenoh::qos::CongestionControl;

/// Queries `selector` (with `payload`, if any) and decodes the first reply as an `M`; also
/// returns the bytes the query and the reply carried. `what` names the answer in errors; an
/// error reply comes back as its text.
pub async fn ask_message<M: Message>(
    session: &zenoh::Session,
    selector: &str,
    payload: Option<Vec<u8>>,
    timeout: Duration,
    what: &str,
) -> Result<(M, u64), String> {
    let sent = payload.as_ref().map_or(0, |p| p.len() as u64);
    let mut get = session
        .get(selector)
        .congestion_control(CongestionControl::Block)
        .timeout(timeout);
    if let Some(p) = payload {
        get = get.payload(p);
    }
    let replies = get.await.map_err(|e| format!("querying {selector}: {e}"))?;
    let reply = replies.recv_async().await.map_err(|_| {
        format!(
            "no {what} from {selector}: nobody answers there, or not within {:.0} s",
            timeout.as_secs_f64()
        )
    })?;
    match reply.result() {
        Ok(sample) => {
            let bytes = sample.payload().to_bytes().into_owned();
            let n = sent + bytes.len() as u64;
            gasflow_schemas::decode(Buffer::from_vec(bytes))
                .map(|m| (m, n))
                .map_err(|e| format!("the {what} from {selector}: {e}"))
        }
        Err(e) => Err(String::from_utf8_lossy(&e.payload().to_bytes()).into_owned()),
    }
}
