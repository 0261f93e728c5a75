//! The web tier of ncs: the thesis's web server and middle server (thesis Ch. 6) in one
//! process, between the users' browsers or scripts and the nodes' run control.
//!
//! - [`store`]: users, sessions, bookings and the audit log in SQLite;
//! - [`service`]: the REST routes over the token and booking core (`ncs_web_core`), the
//!   store and the plant;
//! - [`instant`]: instants as the API takes them (Unix milliseconds or RFC 3339);
//! - [`plant`]: the controller's law (parameter ranges) and the run-control link to the nodes;
//! - [`page`]: the browser page (`web/static/`), embedded in the binary.
//! - [`telemetry`]: the UDP receiver of the nodes' telemetry and the hub that fans it out;
//! - [`foxglove`]: `GET /ws`, the telemetry over the Foxglove WebSocket protocol;
//! - [`routes`]: the router over both;
//! - [`origin`]: the `Origin` check of the state-changing JSON routes;
//! - [`tls`]: HTTPS, the TLS listener and its certificate and key;
//! - [`virtual_time`]: the service over a virtual-time run (`ncs sim --serve`).
//!
//! `docs/web.md` describes the routes, the levels and the token rules.
#![forbid(unsafe_code)]

pub mod foxglove;
pub mod instant;
pub mod origin;
pub mod page;
pub mod plant;
pub mod routes;
pub mod service;
pub mod store;
pub mod telemetry;
pub mod tls;
pub mod virtual_time;
