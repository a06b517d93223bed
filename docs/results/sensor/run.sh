# The default forecast shield through modelled operator sensors, 40 validation operators, then
# the chosen settings once on 40 test operators.
# usage: bash docs/results/sensor/run.sh   (runs/sensor/NAME/episodes.csv per setting)
set -e
run() {  # NAME SENSOR-FIELDS...
    name=$1; shift
    MUJOCO_GL=egl .venv/bin/chico-hrc eval curves --out runs/sensor/$name --split ${SPLIT:-validation} \
        --episodes 40 --workers 2 --no-progress --controllers "${CONTROLLERS:-forecast_yield:alpha=0.07}" \
        ${1:+--sensor "$@"} > runs/sensor/$name.log 2>&1
}
mkdir -p runs/sensor
CONTROLLERS=full_speed,forecast_yield:alpha=0.07 run exact
run lat040 latency_s=0.04
run lat080 latency_s=0.08
run lat120 latency_s=0.12
run lat200 latency_s=0.2
run noise10 noise_m=0.01
run noise20 noise_m=0.02
run noise40 noise_m=0.04
run drop10 dropout=0.1
run drop30 dropout=0.3
run off03 offset_m=0.03
run off06 offset_m=0.06
run camera latency_s=0.08 noise_m=0.02 dropout=0.05 offset_m=0.03
# the shield told the sensor's latency (ShieldConfig.latency_s): forecast and margins read ahead
CONTROLLERS=forecast_yield:alpha=0.07,latency_s=0.04 run lat040_comp latency_s=0.04
CONTROLLERS=forecast_yield:alpha=0.07,latency_s=0.08 run lat080_comp latency_s=0.08
CONTROLLERS=forecast_yield:alpha=0.07,latency_s=0.12 run lat120_comp latency_s=0.12
CONTROLLERS=forecast_yield:alpha=0.07,latency_s=0.2 run lat200_comp latency_s=0.2
CONTROLLERS=forecast_yield:alpha=0.07,latency_s=0.08 run camera_comp latency_s=0.08 noise_m=0.02 dropout=0.05 offset_m=0.03
# margins calibrated through the camera's noise, lost frames and offsets (latency: the shield's)
MUJOCO_GL=egl .venv/bin/chico-hrc forecaster calibrate --checkpoint sesgcn --clearance \
    --out runs/sensor/sesgcn_camera.calibration.json --overwrite --no-progress \
    --data ../shared/motion/human-robot-animations ../shared/motion/cmu-mocap-subject62 \
    operators:validation:40 --sensor noise_m=0.02 dropout=0.05 offset_m=0.03
CAL=calibration=runs/sensor/sesgcn_camera.calibration.json
CONTROLLERS=forecast_yield:alpha=0.07,latency_s=0.08,$CAL run camera_comp_cal latency_s=0.08 noise_m=0.02 dropout=0.05 offset_m=0.03
CONTROLLERS=forecast_yield:alpha=0.02,latency_s=0.08 run camera_comp_a02 latency_s=0.08 noise_m=0.02 dropout=0.05 offset_m=0.03
CONTROLLERS=forecast_yield:alpha=0.02,latency_s=0.08,$CAL run camera_comp_cal_a02 latency_s=0.08 noise_m=0.02 dropout=0.05 offset_m=0.03
CONTROLLERS=forecast_yield:alpha=0.01,latency_s=0.08,$CAL run camera_comp_cal_a01 latency_s=0.08 noise_m=0.02 dropout=0.05 offset_m=0.03
CONTROLLERS=forecast_yield:alpha=0.02,latency_s=0.08 run lat080_comp_a02 latency_s=0.08
CONTROLLERS=forecast_yield:alpha=0.02 run lat080_a02 latency_s=0.08
# the test split, once, for the settings chosen above (runs/sensor/test_*)
export SPLIT=test
CONTROLLERS=full_speed,forecast_yield:alpha=0.07 run test_exact
run test_lat080 latency_s=0.08
CONTROLLERS=forecast_yield:alpha=0.02,latency_s=0.08 run test_lat080_comp_a02 latency_s=0.08
run test_camera latency_s=0.08 noise_m=0.02 dropout=0.05 offset_m=0.03
CONTROLLERS=forecast_yield:alpha=0.01,latency_s=0.08,$CAL run test_camera_comp_cal_a01 latency_s=0.08 noise_m=0.02 dropout=0.05 offset_m=0.03
