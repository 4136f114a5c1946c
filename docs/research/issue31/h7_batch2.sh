# h7: shaper 0.12 s / box 20 (zero at the outer Nyquist frequency) with the attitude-response outer MPC
SH="inner.shaper_duration=0.12 inner.shaper_box=20"
$PY h7_outer.py S20 $SH --points=0,7,9,11,14,17 && $PY eval_outer.py S20 0.12,20 --points=0,7,9,11,14,17
$PY h7_outer.py M20 $SH --taps=0.1352,0.358,0.3583,0.1557,0.0223/0.0763,0.4107,0.4787,0.0918,-0.0788 --points=0,7,9,11,14,17 && $PY eval_outer.py M20 0.12,20 --points=0,7,9,11,14,17
