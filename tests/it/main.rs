//! Cross-crate tests: software-in-the-loop flights of the real firmware against the simulator, host flying, the localization server, the camera node, the dashboard, the demo, and third-party clients and oracles.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

mod camera_clock;
mod camera_node;
mod console_cli;
mod core_sim;
mod dashboard_browser;
mod demo_cli;
mod depth_eval;
mod depth_localize;
mod depth_plane_oracle;
mod discover_netns;
mod fence;
mod flightlog_cli;
mod fly_sil;
mod house;
mod inputs;
mod link_attacks;
mod localize_cli;
mod localize_flying;
mod localize_replay;
mod localize_sil;
mod localize_tracking;
mod navdata_cli;
mod node_crosscheck;
mod readme;
mod sil;
mod sim_net;
mod sim_netns;
mod third_party_clients;
mod vclock_localize;
mod vclock_sil;
mod vision_cli;
mod vision_opencv;
mod vision_sources;
mod viz_http;
mod vlab_demo;
