//! The teaching HTTP API and its page, as a plain library: the caller feeds camera frames with
//! [`TeachServer::set_frame`] and receives accepted demonstrations through a
//! [`DemonstrationSink`] (the durable [`task_store`]); the Zenoh wiring is the `teach/web`
//! operator's ([`crate::web_operator`]).
//!
//! The server's state is in `state.rs`, the router and the token check in `routes.rs`, the
//! request handlers in `handlers.rs`; the page itself (`web/` beside `src/`) is embedded.
//!
//! One click session per client: the page sends a random id in the `X-Gasflow-Session` header
//! (a client without it gets one session per token), so several teachers click at once without
//! mixing; sessions are bounded in number and expire unused ([`session_table`]). Every `/api`
//! route needs `Authorization: Bearer TOKEN` (401 without; [`auth`]); bodies are limited in size;
//! clicks are checked against the frame; task names cannot escape a directory ([`task_name`]).
//! HTTPS is optional ([`tls`]). The server bounds connections, header and request time, and
//! sets security headers on every answer ([`serve`]).
//!
//! | method and path | body | answer |
//! |---|---|---|
//! | `GET /` , `/app.js`, `/style.css` | | the page (no token: it asks for one) |
//! | `GET /api/state` | | [`SessionState`] |
//! | `GET /api/frame.png[?id=N]` | | the frame being segmented, PNG (with `id`: 404 unless it is frame N) |
//! | `POST /api/session` | | start over on the latest frame: [`SessionState`] |
//! | `POST /api/click` | `{"x":..,"y":..,"positive":true}` | [`SessionState`] |
//! | `POST /api/undo`, `/api/redo`, `/api/reset` | | [`SessionState`] |
//! | `POST /api/review` | | start over on the newest frame that has a prediction: [`SessionState`] |
//! | `POST /api/accept` | `{"task":"cup_handle"}` | [`Accepted`] once the sink stored it (and the publisher published it) |
//! | `GET /api/tasks` | | [`TaskList`] |
//! | `POST /api/tasks` | `{"name":"cup_handle"}` | [`TaskList`] (201; 409 if it exists) |
//! | `POST /api/tasks/rename` | `{"from":"cup","to":"cup_handle"}` | [`TaskList`] (404 / 409) |
//! | any other `/api` path | | 404, `{"error": ...}` naming it |

pub mod auth;
mod handlers;
mod routes;
pub mod serve;
pub mod session_table;
mod state;
pub mod task_name;
pub mod task_store;
pub mod tls;

pub use handlers::{Accepted, SessionState, TaskList, TaskSummary};
pub use state::{
    AdaptationStatus, DEFAULT_MAX_BODY_BYTES, Demonstration, DemonstrationSink, FrameOrigin,
    MAX_ADAPTATION_TASKS, PublishRequest, RECENT_FRAMES, TeachServer,
};
