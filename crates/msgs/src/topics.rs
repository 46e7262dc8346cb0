//! The topic table: every topic's name, payload type, nominal rate, producer and consumers.
//! The README's table is generated from [`TOPICS`] (`m7 topics list --table`) and a test checks
//! that the two agree.

use crate::*;
use core::marker::PhantomData;

/// Whether a topic carries a fixed-size message or a camera frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TopicKind {
    /// A fixed-size [`Message`].
    Message,
    /// A camera frame: `[u8]` pixels with a [`FrameHeader`] user header.
    Image,
}

/// Static description of one topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicInfo {
    /// Topic name relative to the instance (`imu`, `camera/down`).
    pub name: &'static str,
    /// Payload type name (`m7_msgs/Imu`, `m7_msgs/Image` for frames).
    pub type_name: &'static str,
    /// Message or image.
    pub kind: TopicKind,
    /// Nominal rate, human readable (`200 Hz`, `on event`).
    pub rate: &'static str,
    /// Producing stage (or stages, in simulation / on the vehicle).
    pub producer: &'static str,
    /// Consuming stages.
    pub consumers: &'static str,
    /// Recorded by the MCAP `default` profile (estimates, decisions, truth, events).
    pub in_default_log: bool,
    /// A possible boundary input of the companion graph (sensors, cameras, the autopilot's
    /// MAVLink bytes, the simulator's stand-in detections): recorded at full rate by the
    /// `replay` profile. `m7 replay` re-publishes those the companion reads and no companion
    /// stage publishes.
    pub replay_input: bool,
}

/// A typed handle of a message topic.
#[derive(Debug)]
pub struct Topic<T: Message> {
    /// The topic's static description.
    pub info: &'static TopicInfo,
    _payload: PhantomData<fn() -> T>,
}

impl<T: Message> Clone for Topic<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T: Message> Copy for Topic<T> {}

impl<T: Message> Topic<T> {
    /// A topic outside [`TOPICS`] (runtime-internal, such as the graph's stop signal).
    pub const fn internal(info: &'static TopicInfo) -> Topic<T> {
        Topic {
            info,
            _payload: PhantomData,
        }
    }

    /// The topic's name.
    pub const fn name(&self) -> &'static str {
        self.info.name
    }
}

/// A handle of a camera topic (`[u8]` slice with a [`FrameHeader`]).
#[derive(Debug, Clone, Copy)]
pub struct ImageTopic {
    /// The topic's static description.
    pub info: &'static TopicInfo,
    /// Camera id ([`camera_id`]).
    pub camera_id: u32,
}

/// Called by [`visit_topics`] once per topic with its payload type.
pub trait TopicVisitor {
    /// A message topic.
    fn message<T: Message>(&mut self, topic: Topic<T>);
    /// A camera topic.
    fn image(&mut self, topic: ImageTopic);
}

macro_rules! topic_table {
    (
        messages { $( $(#[$m:meta])* $cname:ident : $ty:ident = $name:literal, $rate:literal, $prod:literal, $cons:literal, default=$dl:literal, input=$ri:literal; )* }
        images { $( $(#[$im:meta])* $iname:ident = $iid:path, $itopic:literal, $irate:literal, $iprod:literal, $icons:literal; )* }
    ) => {
        /// Every topic, in a fixed order (messages first, then cameras).
        pub static TOPICS: &[TopicInfo] = &[
            $( TopicInfo { name: $name, type_name: <$ty as Message>::TYPE_NAME, kind: TopicKind::Message,
                rate: $rate, producer: $prod, consumers: $cons, in_default_log: $dl, replay_input: $ri }, )*
            $( TopicInfo { name: $itopic, type_name: "m7_msgs/Image", kind: TopicKind::Image,
                rate: $irate, producer: $iprod, consumers: $icons, in_default_log: true, replay_input: true }, )*
        ];

        #[allow(non_camel_case_types, dead_code, clippy::upper_case_acronyms)]
        #[repr(usize)]
        enum Index { $( $cname, )* $( $iname, )* }

        $(
            $(#[$m])*
            pub const $cname: Topic<$ty> = Topic { info: &TOPICS[Index::$cname as usize], _payload: PhantomData };
        )*
        $(
            $(#[$im])*
            pub const $iname: ImageTopic = ImageTopic { info: &TOPICS[Index::$iname as usize], camera_id: $iid };
        )*

        /// Every camera topic, indexed by [`camera_id`].
        pub const CAMERAS: &[ImageTopic] = &[ $( $iname, )* ];

        /// Calls `v` once for every topic with its payload type, in [`TOPICS`] order.
        pub fn visit_topics<V: TopicVisitor>(v: &mut V) {
            $( v.message($cname); )*
            $( v.image($iname); )*
        }
    };
}

topic_table! {
    messages {
        /// Simulation clock, one per lockstep tick.
        CLOCK: Clock = "clock", "tick rate (sim)", "arena_sim / m7 replay", "log, tools", default=true, input=true;
        /// IMU samples.
        IMU: Imu = "imu", "200 Hz (≤ 1 kHz)", "arena_sim / mavlink_link", "vio, log", default=true, input=true;
        /// Downward rangefinder.
        RANGE: Range = "range", "50 Hz", "arena_sim / mavlink_link", "vio, grid_loc, log", default=true, input=true;
        /// VIO estimate.
        ODOMETRY: Odometry = "odometry", "150 Hz", "vio", "grid_loc, ukf, traj, mavlink_link, log", default=true, input=false;
        /// Grid localization fix.
        GRID_FIX: GridFix = "grid_fix", "≤ 150 Hz", "grid_loc", "vio, ukf, log", default=true, input=false;
        /// Target detections.
        TARGETS: Targets = "targets", "`vision.rate` (10 Hz)", "vision (arena_sim's stand-in detector without rendering)", "ukf, log", default=true, input=true;
        /// Obstacle detections.
        OBSTACLES: Obstacles = "obstacles", "`vision.rate` (10 Hz)", "vision (arena_sim's stand-in detector without rendering)", "ukf, traj, log", default=true, input=true;
        /// Tracks of every ground robot.
        TRACKS: Tracks = "tracks", "30 Hz", "ukf", "mdp, log", default=true, input=false;
        /// Planner decisions.
        DECISION: Decision = "decision", "on change (≤ 10 Hz)", "mission (mdp planner; the demonstration flight in tests)", "traj, log", default=true, input=false;
        /// The mission's touches and blocks, as its own sensors saw them.
        MANEUVER: Maneuver = "maneuver", "on event", "mission", "ukf, log", default=true, input=false;
        /// Planned trajectories.
        TRAJECTORY: Trajectory = "trajectory", "on replan", "traj", "log", default=true, input=false;
        /// Offboard setpoints.
        SETPOINT: Setpoint = "setpoint", "≥ 50 Hz", "traj", "mavlink_link, log", default=true, input=false;
        /// Autopilot and link status.
        VEHICLE_STATUS: VehicleStatus = "vehicle_status", "10 Hz + on change", "mavlink_link", "mission, mdp, traj, log", default=true, input=false;
        /// The autopilot's state estimate, in m7's frames.
        VEHICLE_LOCAL_POSITION: VehicleLocalPosition = "vehicle_local_position", "50 Hz", "mavlink_link", "mission, traj, ukf, log", default=true, input=false;
        /// Commands to the autopilot (arm, modes, land, kill).
        VEHICLE_COMMAND: VehicleCommand = "vehicle_command", "on demand", "mission", "mavlink_link, log", default=true, input=false;
        /// Outcomes of the commands.
        VEHICLE_COMMAND_ACK: VehicleCommandAck = "vehicle_command_ack", "on demand", "mavlink_link", "mission, log", default=true, input=false;
        /// Health of each real camera's stream.
        CAMERA_STATUS: CameraStatus = "camera_status", "1 Hz per camera + on change", "camera driver (`m7 fly`)", "log, tools", default=true, input=false;
        /// Operator messages: the autopilot's STATUSTEXT.
        LOG_TEXT: LogText = "log_text", "on event", "mavlink_link", "log", default=true, input=false;
        /// MAVLink frames companion → autopilot (in-process link of `m7 sim`).
        MAVLINK_TO_AUTOPILOT: MavlinkFrame = "mavlink/to_autopilot", "≈ 60 Hz", "mavlink_link", "arena_sim (autopilot), log", default=true, input=false;
        /// MAVLink frames autopilot → companion (in-process link of `m7 sim`; in `m7 fly` what
        /// the link received, for the log).
        MAVLINK_FROM_AUTOPILOT: MavlinkFrame = "mavlink/from_autopilot", "≈ 200 Hz", "arena_sim (autopilot) / mavlink_link (`m7 fly`, logged) / m7 replay", "mavlink_link, log", default=true, input=true;
        /// Simulator ground truth.
        TRUTH: Truth = "truth", "50 Hz", "arena_sim", "log, tests", default=true, input=false;
        /// Game events and score.
        EVENTS: Events = "events", "on event", "arena_sim", "log, tests", default=true, input=false;
    }
    images {
        /// Downward camera.
        CAMERA_DOWN = camera_id::DOWN, "camera/down", "150 Hz", "arena_sim (renderer) / camera driver", "vio, grid_loc, log";
        /// Front oblique camera.
        CAMERA_FRONT = camera_id::FRONT, "camera/front", "30 Hz", "arena_sim (renderer) / camera driver", "vision, log";
        /// Left oblique camera.
        CAMERA_LEFT = camera_id::LEFT, "camera/left", "30 Hz", "arena_sim (renderer) / camera driver", "vision, log";
        /// Right oblique camera.
        CAMERA_RIGHT = camera_id::RIGHT, "camera/right", "30 Hz", "arena_sim (renderer) / camera driver", "vision, log";
        /// Back oblique camera.
        CAMERA_BACK = camera_id::BACK, "camera/back", "30 Hz", "arena_sim (renderer) / camera driver", "vision, log";
        /// Stereo left.
        CAMERA_STEREO_LEFT = camera_id::STEREO_LEFT, "camera/stereo_left", "30 Hz", "arena_sim (renderer) / camera driver", "vision, log";
        /// Stereo right.
        CAMERA_STEREO_RIGHT = camera_id::STEREO_RIGHT, "camera/stereo_right", "30 Hz", "arena_sim (renderer) / camera driver", "vision, log";
    }
}

/// Looks a topic up by name.
pub fn find(name: &str) -> Option<&'static TopicInfo> {
    TOPICS.iter().find(|t| t.name == name)
}

/// The topic table as a Markdown table (the README's copy is checked against it).
pub fn markdown_table() -> String {
    let mut s =
        String::from("| topic | payload | rate | producer | consumers |\n|---|---|---|---|---|\n");
    for t in TOPICS {
        s.push_str(&format!(
            "| `{}` | `{}` | {} | {} | {} |\n",
            t.name, t.type_name, t.rate, t.producer, t.consumers
        ));
    }
    s
}
