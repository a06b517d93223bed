# usage: run_sg.sh NAME -- train args... (SeS-GCN dense teacher without the Vicon clips; eval on them)
name=$1; shift 2
P="procedural:{hammer,lift,place-hp,place-lp,polish,span_heavy,span_light}:{0,1}"; eval "specs=($P)"
MUJOCO_GL=egl .venv/bin/chico-hrc forecaster train --data ../shared/motion/cmu-mocap-subject62 ../shared/motion/cmu-mocap-expmap "${specs[@]}" --out runs/oos/$name --stride 2 --source-stride procedural=6 --teacher-epochs 25 --student-epochs 1 --time-budget 1200 --teacher-share 0.97 --seed 0 --rotate 15 --time-scale 0.8 1.2 --bone-scale 0.05 --no-progress "$@" > runs/oos/$name.log 2>&1
MUJOCO_GL=egl .venv/bin/chico-hrc forecaster eval --checkpoint runs/oos/$name/teacher.pt --data ../shared/motion/human-robot-animations --split val --json runs/oos/${name}_eval.json > runs/oos/${name}_eval.log 2>&1
