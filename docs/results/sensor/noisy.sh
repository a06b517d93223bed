# Forecasters trained on sensor-corrupted inputs (--input-noise 0.02 --input-dropout 0.05),
# against the shipped ones: clean MPJPE, then closed loop on 40 validation operators, exact and
# through the camera sensor (told its latency, margins calibrated through it).
# usage: bash docs/results/sensor/noisy.sh NAME CHECKPOINT   (e.g. sg_ft runs/noisy/sg_ft/student.pt)
set -e
name=$1; ckpt=$2
CAMERA="latency_s=0.08 noise_m=0.02 dropout=0.05 offset_m=0.03"
DATA="../shared/motion/human-robot-animations ../shared/motion/cmu-mocap-subject62 operators:validation:40"
C=".venv/bin/chico-hrc"
export MUJOCO_GL=egl
mkdir -p runs/noisy
$C forecaster eval --checkpoint $ckpt --data ../shared/motion --split val \
    --json runs/noisy/${name}_eval.json > runs/noisy/${name}_eval.log 2>&1
$C forecaster calibrate --checkpoint $ckpt --clearance --overwrite --no-progress \
    --out runs/noisy/${name}.calibration.json --data $DATA > runs/noisy/${name}_cal.log 2>&1
$C forecaster calibrate --checkpoint $ckpt --clearance --overwrite --no-progress \
    --out runs/noisy/${name}_camera.calibration.json --data $DATA --sensor noise_m=0.02 \
    dropout=0.05 offset_m=0.03 >> runs/noisy/${name}_cal.log 2>&1
F="forecast_yield:forecaster=$ckpt"
$C eval curves --out runs/noisy/${name}_exact --split validation --episodes 40 --workers 2 \
    --no-progress --controllers "$F,alpha=0.07,calibration=runs/noisy/${name}.calibration.json" \
    > runs/noisy/${name}_exact.log 2>&1
$C eval curves --out runs/noisy/${name}_camera --split validation --episodes 40 --workers 2 \
    --no-progress --sensor $CAMERA --controllers "$F,alpha=0.07,latency_s=0.08,calibration=runs/noisy/${name}_camera.calibration.json,$F,alpha=0.02,latency_s=0.08,calibration=runs/noisy/${name}_camera.calibration.json" \
    > runs/noisy/${name}_camera.log 2>&1
# (run once by hand after the validation runs above, for all four models at alpha 0.02:)
# CAM="latency_s=0.08 noise_m=0.02 dropout=0.05 offset_m=0.03"; Y=forecast_yield:alpha=0.02,latency_s=0.08
# chico-hrc eval curves --out runs/noisy/test_camera --split test --episodes 40 --workers 2 \
#   --sensor $CAM --controllers "$Y,forecaster=assets/dctmlp.pt,calibration=runs/noisy/dctmlp_camera.calibration.json,\
# $Y,forecaster=runs/noisy/mlp/student.pt,calibration=runs/noisy/mlp_camera.calibration.json,\
# $Y,calibration=runs/sensor/sesgcn_camera.calibration.json,\
# $Y,forecaster=runs/noisy/sg_ft/student.pt,calibration=runs/noisy/sg_ft_camera.calibration.json"
