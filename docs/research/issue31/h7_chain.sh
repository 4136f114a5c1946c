# h7: run batch 3 then batch 4 (one heavy process at a time)
while pgrep -f "sh h7_batch3.sh" > /dev/null; do sleep 5; done
sh h7_batch4.sh
