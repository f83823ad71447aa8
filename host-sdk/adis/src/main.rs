//! `adis`: the ADIS host command line. Each subcommand is a module of [`cli`].

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

mod cli;

#[derive(Parser, Debug)]
#[command(
    name = "adis",
    version,
    about = "ADIS: an indoor lab for drone navigation and control"
)]
struct Cli {
    #[command(subcommand)]
    command: Top,
}

#[derive(Subcommand, Debug)]
enum Top {
    /// Work with the drone's navdata stream.
    #[command(subcommand)]
    Navdata(cli::navdata::NavdataCmd),
    /// Simulate AR.Drone 2.0 drones on this machine, as real ones behave on the network.
    Sim(cli::sim::SimArgs),
    /// Fly drones from this computer: the onboard firmware's flight core, controllers, failsafes
    /// and console, talking to each drone over the network (docs/host-control.md).
    Fly(cli::fly::FlyArgs),
    /// Send one command to a drone's controller over the ADIS link, retried until acknowledged
    /// (an emergency: several copies at once, never waiting).
    Command(cli::command::CommandArgs),
    /// The onboard console of a drone (adis-fw, or adis fly's), logged in from the lab key;
    /// or, with --answer, the login answer to type into plain telnet.
    Console(cli::console::ConsoleArgs),
    /// Calibrate a ceiling camera: lens distortion and floor homography from a marker pattern.
    Calibrate(Box<cli::calibrate::CalibrateArgs>),
    /// Find the markers in images (or webcam frames) and print their floor positions.
    Locate {
        /// The camera file written by `adis calibrate`.
        #[arg(long)]
        camera: PathBuf,
        /// One JSON object per marker.
        #[arg(long)]
        json: bool,
        /// Write an image of every candidate blob and why it was kept or rejected (area,
        /// circularity, colour, border) here, PNG (OUT-2.png... for the next frames), with the
        /// list beside it (OUT.json).
        #[arg(long, value_name = "OUT.png")]
        explain: Option<PathBuf>,
        #[command(flatten)]
        input: cli::locate::InputArgs,
        #[command(flatten)]
        detect: cli::locate::DetectArgs,
    },
    /// Measure the markers' colours in a frame (hue, saturation, value in this light) and print
    /// the detector thresholds that accept them all.
    Colour(cli::colour::ColourArgs),
    /// Render frames of the simulated ceiling camera (PNG files).
    Render(cli::render::RenderArgs),
    /// Write the true calibration (camera file) of a simulated ceiling camera hung at a given
    /// place: what `source = "render"` cameras need.
    SimCamera(cli::sim_camera::SimCameraArgs),
    /// The localization server: cameras in, tracked markers out to the drones at camera rate.
    Localize(cli::localize::LocalizeArgs),
    /// Find the lab's drones and cameras on the network: ping sweep, ARP cache, registry.
    Discover(cli::discover::DiscoverArgs),
    /// Record the lab's link traffic (fixes, telemetry, commands) into an MCAP flight log.
    Record(cli::record::RecordArgs),
    /// Draw a flight log's trajectories, fix rate and set-point errors as PNG figures.
    Plot(cli::plot::PlotArgs),
    /// A remote camera node: capture and detect here, send the detections to the
    /// localization server; a live web view (docs/camera-node.md).
    Camera(cli::camera::CameraArgs),
    /// Evaluations of the localization system (paper section 7).
    #[command(subcommand)]
    Eval(cli::eval::EvalCmd),
    /// The dashboard: a live floor map, per-drone telemetry and controls, in a web browser
    /// (docs/dashboard.md).
    Viz(cli::viz::VizArgs),
    /// A whole simulated lab on this machine: 2 drones, 4 ceiling cameras, the localization
    /// server, one adis-fw per drone and the dashboard (docs/dashboard.md).
    Demo(cli::demo::DemoArgs),
    /// The ROS 2 bridge: fixes, odometry, tf, battery and state on DDS; commands and
    /// set-points from ROS 2 to the drones (docs/ros2.md).
    Ros2(cli::ros2::Ros2Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        // `adis locate ... | head`: the reader has gone, nothing left to say.
        Err(e)
            if e.downcast_ref::<std::io::Error>()
                .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe) =>
        {
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    use cli::eval::EvalCmd;
    use cli::navdata::NavdataCmd;
    match cli.command {
        Top::Navdata(NavdataCmd::Decode { files, json }) => cli::navdata::decode_cmd(&files, json),
        Top::Navdata(cmd @ NavdataCmd::Capture { .. }) => cli::navdata::capture_cmd(cmd),
        Top::Sim(args) => cli::sim::sim_cmd(args),
        Top::Fly(args) => cli::fly::fly_cmd(args),
        Top::Command(args) => cli::command::command_cmd(args),
        Top::Console(args) => cli::console::console_cmd(args),
        Top::Calibrate(args) => cli::calibrate::calibrate_cmd(&args),
        Top::Locate {
            camera,
            json,
            explain,
            input,
            detect,
        } => cli::locate::locate(&camera, &input, &detect, json, explain.as_deref()),
        Top::Colour(args) => cli::colour::colour_cmd(&args),
        Top::Render(args) => cli::render::render_cmd(&args),
        Top::SimCamera(args) => cli::sim_camera::sim_camera_cmd(&args),
        Top::Localize(a) => cli::localize::localize_cmd(&a),
        Top::Camera(a) => cli::camera::camera_cmd(&a),
        Top::Eval(EvalCmd::Tracking(a)) => cli::eval::tracking_cmd(&a),
        Top::Eval(EvalCmd::Unsynchronized(a)) => cli::eval::unsynchronized_cmd(&a),
        Top::Eval(EvalCmd::Vision(cmd)) => cli::eval::eval_cmd(&cmd),
        Top::Eval(EvalCmd::Depth(a)) => cli::eval::eval_depth(&a),
        Top::Discover(a) => cli::discover::discover_cmd(&a),
        Top::Record(a) => cli::record::record_cmd(&a),
        Top::Plot(a) => cli::plot::plot_cmd(&a),
        Top::Viz(a) => cli::viz::viz_cmd(&a),
        Top::Demo(a) => cli::demo::demo_cmd(&a),
        Top::Ros2(a) => cli::ros2::ros2_cmd(&a),
    }
}
