# Lost frames put back (ShieldConfig.lost_frames="restore", the default) against the frames as
# the sensor repeats them ("hold", the behaviour before), same episodes, 40 operators each.
# usage: bash docs/results/sensor/lost/run.sh   (runs/lost/NAME/episodes.csv per row)
# then:  python docs/results/sensor/summary.py runs/lost/*/episodes.csv
set -e
run() {  # SPLIT NAME CONTROLLERS SENSOR-FIELDS...
    split=$1 name=$2 controllers=$3; shift 3
    MUJOCO_GL=egl chico-hrc eval curves --out runs/lost/$name --split $split --episodes 40 \
        --workers 2 --no-progress --controllers "$controllers" --sensor "$@" > runs/lost/$name.log 2>&1
}
mkdir -p runs/lost
F=forecast_yield:alpha=0.07
T=$F,latency_s=0.08
CAM="latency_s=0.08 noise_m=0.02 dropout=0.05 offset_m=0.03"
run validation drop10_val "$F,$F,lost_frames=hold" dropout=0.1
run validation drop30_val "$F,$F,lost_frames=hold" dropout=0.3
run validation camera_val "$F,$F,lost_frames=hold,$T,$T,lost_frames=hold" $CAM
run validation gated_camera_val "$T,forecaster=dctmlp,$T,forecaster=dctmlp_gated" $CAM
# margins calibrated through the camera, lost frames put back (the default of calibrate now)
MUJOCO_GL=egl chico-hrc forecaster calibrate --checkpoint sesgcn --clearance \
    --out runs/lost/sesgcn_camera_restore.calibration.json --overwrite --no-progress \
    --data ../shared/motion/human-robot-animations ../shared/motion/cmu-mocap-subject62 \
    operators:validation:40 --sensor noise_m=0.02 dropout=0.05 offset_m=0.03
C=forecast_yield:latency_s=0.08,calibration=runs/lost/sesgcn_camera_restore.calibration.json
run validation camera_cal_val "$C,alpha=0.07,$C,alpha=0.02,$C,alpha=0.01" $CAM
# the test split, once
run test drop30_test "$F,$F,lost_frames=hold" dropout=0.3
run test camera_test "$F,$F,lost_frames=hold,$T,$T,lost_frames=hold" $CAM
run test gated_camera_test "$T,forecaster=dctmlp,$T,forecaster=dctmlp_gated" $CAM
run test camera_cal_test "$C,alpha=0.01" $CAM
# calibrated through the camera (lost frames put back), alpha 0.02: the DCT-MLP and dctmlp_gated
D="../shared/motion/human-robot-animations ../shared/motion/cmu-mocap-subject62 operators:validation:40"
for m in dctmlp dctmlp_gated; do
    MUJOCO_GL=egl chico-hrc forecaster calibrate --checkpoint $m --clearance --overwrite \
        --no-progress --out runs/lost/${m}_camera_restore.calibration.json --data $D \
        --sensor noise_m=0.02 dropout=0.05 offset_m=0.03
done
G="forecast_yield:latency_s=0.08,alpha=0.02"
M="$G,forecaster=dctmlp,calibration=runs/lost/dctmlp_camera_restore.calibration.json"
N="$G,forecaster=dctmlp_gated,calibration=runs/lost/dctmlp_gated_camera_restore.calibration.json"
run validation gated_cal_val "$M,$N" $CAM
run test gated_cal_test "$M,$N" $CAM
# hidden joints (SensorConfig.occlusion: 30 % of the time, spells of 0.2 s on average)
run validation occl30_final_val "$F" occlusion=0.3
run test occl30_test "$F,$F,lost_frames=hold" occlusion=0.3
# (occl30_val, occl30_limb_val, occl30_carry_val: the same command at the commits of the
#  candidates in sensor.md; hold on validation is occl30_val's second point)
