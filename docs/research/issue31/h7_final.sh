# h7: the retained variant (box-20 shaper, measured taps, R x2) at the six points, the paper scenario
# flown with it, then the hardware loop (candidate C, yaw 12 rad/s) with disks
while pgrep -f "sh h7_batch4.sh" > /dev/null; do sleep 5; done
SH="inner.shaper_duration=0.12 inner.shaper_box=20"
$PY h7_outer.py M20R2 $SH --taps=0.1352,0.358,0.3583,0.1557,0.0223/0.0763,0.4107,0.4787,0.0918,-0.0788 --R=2 --fly=0 --points=0,7,9,11,14,17 && $PY h7_eval.py M20R2 0.12,20 --bw=4,20,20,12 --points=0,7,9,11,14,17 --full
