# SFT that runs on a CPU: a tiny Qwen2.5-VL-shaped checkpoint (rmdata.testing.tiny_qwen builds a random one offline)
# for a few steps, to check a data folder and the pipeline end to end:
#   python -m rmdata.testing.tiny_qwen runs/tiny_qwen25vl && rmdata train sft --recipe sft_tiny_cpu
# (or another small local checkpoint: model=DIR).
kind: sft
model: runs/tiny_qwen25vl
data: datasets/rm65
output_dir: runs/sft_tiny
loss: paper
learning_rate: 1.0e-3
epochs: 1
max_steps: 8
global_batch: 2
per_device_batch: 1
lr_scheduler: constant
bf16: false
use_cpu: true
activation_checkpointing: false
lora: null
save_steps: 4
save_total_limit: 2
logging_steps: 1
seed: 0
