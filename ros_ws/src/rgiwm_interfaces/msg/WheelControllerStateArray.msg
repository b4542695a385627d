# A batch of consecutive controller states of one rear wheel's controller (batched: fewer
# messages per step on a topic that only the recorder reads), published on
# <wheel>/controller_state by rgiwm_control's controller every recorder_batch_steps answered
# samples (parameter, 1..100, default 10; 1 = one sample per message). The ROS "...Array"
# convention (visualization_msgs/MarkerArray): each sample keeps its own header and the meaning
# WheelControllerState.msg gives it (one per answered encoder sample, its stamp the sample's).
#
# samples: in stamp order within a message, consecutive (step = the previous sample's step + 1),
# none lost and none repeated across the messages of a run: the messages of a run, concatenated,
# are the 1 kHz series in the order the samples were answered. Every message but the last of a
# run holds exactly recorder_batch_steps samples, except one ended early because the next
# sample's stamp was not after the previous one (the car's sample clock re-anchoring backwards
# on its wall epoch, docs/can.md "Time"); the last one (published at the end of the run, and
# before the controller exits on SIGINT/SIGTERM) may hold fewer.

WheelControllerState[] samples
