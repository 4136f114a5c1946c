# h7 hover screen of the attitude-response outer MPC (measured / shaper taps, R, history weight)
for v in "M0R4 --taps=0.2426,0.4281,0.3002,0.0379,0.0243/0.1291,0.6555,0.2508,-0.0394,0.0016 --R=4" "M0R10 --taps=0.2426,0.4281,0.3002,0.0379,0.0243/0.1291,0.6555,0.2508,-0.0394,0.0016 --R=10" "M0h1 --taps=0.2426,0.4281,0.3002,0.0379,0.0243/0.1291,0.6555,0.2508,-0.0394,0.0016 --hw=1" "S0R4 --R=4"; do
  set -- $v
  $PY h7_outer.py $v --points=0 && $PY eval_outer.py $1 0.14,10
done
