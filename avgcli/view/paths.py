"""Every entity path and timeline of avg's Rerun recordings, in one place (docs/view.md).

Timelines:

* ``step`` (sequence): the index of the trace line in the run (0 = ``start``), so one step
  of the timeline is one thing the robot did; ``episode`` (sequence): the episode index;
  ``wall_time`` (timestamp): when the line was written (seconds since the epoch);
* ``avg record``: ``take`` (sequence, one per recorded clip) and ``wall_time``;
* ``avg eval-offline``: ``instruction`` (sequence, one per test instruction).
"""

from __future__ import annotations

STEP = "step"
EPISODE = "episode"
WALL_TIME = "wall_time"
TAKE = "take"
INSTRUCTION_INDEX = "instruction"

# -- run-task and avg view ------------------------------------------------------------------
CAMERA = "camera"
RGB = "camera/rgb"  # Image (H, W, 3), one per capture
DEPTH = "camera/depth"  # DepthImage, metres
DETECTIONS = "camera/rgb/detections"  # Boxes2D: every box of the candidate head, scores
CANDIDATES = "camera/rgb/candidates"  # Boxes2D: the candidate bottles, target score
DESTINATION = "camera/rgb/destination"  # Boxes2D: the chosen bowl, destination score
TARGET = "camera/rgb/target"  # Boxes2D: the bottle being picked now
ATTENTION = "camera/rgb/attention"  # Image RGBA: region attention of the shown object
PLACE = "camera/rgb/place"  # Points2D: where the bottle was placed
AUDIO = "audio"
WAVEFORM = "audio/waveform"  # LineStrips2D: one per clip (x 500/s, y 100 per clip peak)
WAVEFORM_WRIST = "audio/waveform/wrist_speed"  # LineStrips2D: ur driver's wrist speed, same x
WAVEFORM_MOTION = "audio/waveform/motion"  # LineStrips2D: motion_start / motion_end
SPECTROGRAM = "audio/spectrogram"  # Image: log-mel, low frequencies at the bottom
LISTEN = "listen"
POSTERIOR = "listen/posterior"  # BarChart over the contents, one per clip
POSTERIOR_BY = "listen/p"  # Scalars listen/p/<content>, one per clip
P_TARGET = "listen/p_target"  # Scalars: belief P(target) after each clip (active policy)
EIG = "listen/eig"  # Scalars listen/eig/<action>: expected information gain (active)
EVENTS = "task/events"  # TextLog: every trace line
INSTRUCTION = "task/instruction"  # TextDocument: per episode
DECISION = "task/decision"  # TextDocument: what the robot decided and did
SUCCESS = "task/success"  # Scalars 1/0 per episode (where judged)
RUN = "task/run"  # TextDocument (static): the run's settings

# -- avg record -----------------------------------------------------------------------------
TAKE_PLOT = "take/plot"
TAKE_WAVEFORM = "take/plot/waveform"  # LineStrips2D, x 500 per second, y 100 per clip peak
TAKE_WRIST = "take/plot/wrist_speed"  # LineStrips2D, same x; y 100 per peak speed
TAKE_MOTION = "take/plot/motion"  # LineStrips2D: motion_start / motion_end markers
TAKE_SPECTROGRAM = "take/spectrogram"  # Image
TAKE_INFO = "take/info"  # TextLog: id, fill, driver, peak wrist speed
TAKE_PEAK = "take/peak_wrist_speed"  # Scalars rad/s

# -- avg eval-offline -----------------------------------------------------------------------
EVAL_RIGHT = "eval/right"  # image, predicted (green), truth (white) of right instructions
EVAL_WRONG = "eval/wrong"  # the same for wrong ones (predicted in red)
EVAL_TEXT = "eval/instructions"  # TextLog: text, verdict
EVAL_TRA = "eval/tra"  # Scalars: running TRA

#: Pixels per second and per full scale of the waveform plots.
X_PER_S = 500.0
Y_PER_UNIT = 100.0
