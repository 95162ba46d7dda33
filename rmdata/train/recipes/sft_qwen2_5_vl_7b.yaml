# The paper's SFT of Qwen2.5-VL-7B-Instruct on the 65 folded dialogues (its appendix A): AdamW, learning rate 1e-5,
# global batch 32, 15 epochs, on 8 GPUs (A800 there). Needs GPUs: with 8,
#   accelerate launch --config_file rmdata/train/recipes/accelerate/zero2_8gpu.yaml -m rmdata train sft \
#       --recipe sft_qwen2_5_vl_7b
# (global batch 32 = 1 per device x 4 accumulation steps x 8 devices; the accumulation follows the device count).
kind: sft
model: Qwen/Qwen2.5-VL-7B-Instruct   # a local folder, or the id of a copy in the local Hugging Face cache
data: datasets/rm65
output_dir: runs/sft_qwen2_5_vl_7b
loss: paper            # (1/T) sum over turns of each turn's mean token loss; "trl" for TRL's mean over tokens
learning_rate: 1.0e-5
epochs: 15
global_batch: 32
per_device_batch: 1
lr_scheduler: constant # the paper names no schedule for SFT
warmup_steps: 0
weight_decay: 0.0
max_grad_norm: 1.0
bf16: auto
activation_checkpointing: true
lora: null             # full fine-tuning, as the paper; e.g. {r: 64, alpha: 128} for LoRA on the language model
mask_mistakes: false   # the paper trains every folded turn
max_length: null
save_steps: 50
save_total_limit: 2
logging_steps: 1
seed: 0
