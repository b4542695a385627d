# A batch of consecutive ground-truth samples of one rear wheel (batched: fewer messages per
# step on a topic that only the recorder reads), published on <wheel>/ground_truth by rgiwm_sim
# (and the lab car, node /fake_car) every recorder_batch_steps control steps (parameter, 1..100,
# default 10; 1 = one sample per message). The ROS "...Array" convention
# (visualization_msgs/MarkerArray): each sample keeps its own header and the meaning
# WheelGroundTruth.msg gives it; the array adds nothing but the grouping.
#
# samples: in stamp order, consecutive control steps (one per step, none skipped), none lost and
# none repeated across the messages of a run: the messages of a run, concatenated, are the
# 1 kHz series. Every message but the last of a run holds exactly recorder_batch_steps samples;
# the last one (published at the end of the run or before an ordered stop) may hold fewer.

WheelGroundTruth[] samples
