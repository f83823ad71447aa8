//! Twenty mixed AT commands, shared by the benchmark and the allocation test.
use navdata::at::*;

/// Twenty mixed commands: a session start (config, ids, ctrl), movement, LEDs, animations.
pub fn mixed_commands() -> [Command<'static>; 20] {
    [
        Command::ConfigIds {
            session: "d2e081a3",
            user: "be27e2e4",
            application: "d87f7e0c",
        },
        Command::Config {
            key: "general:navdata_demo",
            value: "FALSE",
        },
        Command::Ctrl {
            mode: CtrlMode::ACK,
            arg: 0,
        },
        Command::Config {
            key: "general:navdata_options",
            value: "65537",
        },
        Command::Ftrim,
        Command::Ref(RefFlags::LAND),
        Command::Ref(RefFlags::TAKEOFF),
        Command::Pcmd(Pcmd::hover()),
        Command::Pcmd(Pcmd::progressive(0.1, -0.25, 0.05, 0.3)),
        Command::Comwdg,
        Command::Pcmd(Pcmd::progressive(-0.5, 0.5, -0.125, -1.0)),
        Command::Led {
            animation: 3,
            frequency: 2.0,
            duration: 5,
        },
        Command::Calib { device: 0 },
        Command::Anim {
            animation: 16,
            duration: 5000,
        },
        Command::Config {
            key: "control:altitude_max",
            value: "3000",
        },
        Command::Pcmd(Pcmd::progressive(0.0, 0.0, 0.75, 0.0)),
        Command::Ref(RefFlags::EMERGENCY),
        Command::Ctrl {
            mode: CtrlMode::CFG_GET,
            arg: 0,
        },
        Command::Comwdg,
        Command::Ref(RefFlags::LAND),
    ]
}
