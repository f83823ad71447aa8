//! `adis command`: one reliable command to a drone ([`adis::command`]).

use adis::navdata_tool::capture;
use anyhow::Result;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args, Debug)]
pub struct CommandArgs {
    /// The drone's command address: HOST or HOST:PORT (default port 5572).
    #[arg(long)]
    drone: String,
    /// The lab key file (64 hex digits).
    #[arg(long)]
    key: PathBuf,
    /// This tool's link sender id (0x8000 and up are host tools).
    #[arg(long, default_value_t = 0x8001)]
    sender_id: u16,
    /// The drone's id: the command is sealed for that drone only, and refused by any other
    /// (default: whichever drone answers at --drone).
    #[arg(long)]
    drone_id: Option<u16>,
    /// The lab file: a set-point outside its flight volume ([`adis_localize::config::Lab::volume`])
    /// is refused here, as the drone would refuse it, and not sent.
    #[arg(long)]
    lab: Option<PathBuf>,
    /// Give up after this many seconds without an acknowledgement (above 0, at most 3600).
    #[arg(long, default_value = "5", allow_negative_numbers = true, value_parser = crate::cli::positive_seconds)]
    timeout: adis_common::units::Seconds,
    /// takeoff | land | emergency | start NAME | stop | setpoint X Y Z [YAW] | param NAME VALUE | trim
    #[arg(required = true, trailing_var_arg = true, allow_hyphen_values = true)]
    words: Vec<String>,
}

pub fn command_cmd(a: CommandArgs) -> Result<ExitCode> {
    use adis::command::{self, Outcome};
    let action = command::parse_action(&a.words).map_err(|e| anyhow::anyhow!(e))?;
    anyhow::ensure!(
        a.timeout.get() <= 3600.0,
        "--timeout must be a number of seconds in (0, 3600], got {}",
        a.timeout.get()
    );
    let what = a.words.join(" ");
    if let Some(lab) = &a.lab {
        let volume = adis_localize::config::load(lab)?.volume();
        if let Err(why) = command::check_volume(&action, &volume) {
            println!(
                "{what}: {} (by the lab's flight volume {}; not sent)",
                command::result_text(navdata::link::AckResult::Rejected(why)),
                command::volume_text(&volume)
            );
            return Ok(ExitCode::FAILURE);
        }
    }
    let to = capture::resolve(&a.drone, navdata::link::COMMAND_PORT)?;
    let key = navdata::link::LinkKey::from_file(&a.key)?;
    let timeout_us = a.timeout.as_micros();
    let mut policy = navdata::reliable::RetryPolicy {
        deadline_us: timeout_us,
        ..Default::default()
    };
    policy.emergency_deadline_us = policy.emergency_deadline_us.min(timeout_us);
    let copies = policy.emergency_copies;
    let emergency = matches!(action, navdata::link::Action::Emergency);
    let receiver = a.drone_id.unwrap_or(navdata::link::ANY_RECEIVER);
    match command::send(to, receiver, &key, a.sender_id, action, policy)? {
        Outcome::Acked(done) => {
            println!(
                "{what}: {} (acknowledged after {:.1} ms, {} datagram(s){})",
                command::result_text(done.result),
                done.after_us as f64 / 1000.0,
                done.attempts,
                if emergency {
                    format!(", {copies} sent at once")
                } else {
                    String::new()
                }
            );
            Ok(if done.result == navdata::link::AckResult::Ok {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            })
        }
        Outcome::TimedOut { attempts } => {
            eprintln!(
                "{what}: no acknowledgement from {to} within {} s after {attempts} datagram(s): it may or may not have been applied",
                if emergency { policy.emergency_deadline_us as f64 / 1e6 } else { a.timeout.get() }
            );
            Ok(ExitCode::from(3))
        }
    }
}
