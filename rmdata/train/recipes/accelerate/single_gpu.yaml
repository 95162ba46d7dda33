# One GPU, bf16: accelerate launch --config_file single_gpu.yaml -m rmdata train sft --recipe ...
compute_environment: LOCAL_MACHINE
distributed_type: 'NO'
mixed_precision: bf16
num_machines: 1
num_processes: 1
machine_rank: 0
gpu_ids: '0'
use_cpu: false
