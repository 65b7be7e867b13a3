# Diffuser's temporal U-Net (CleanDiffuser's maze / kitchen width: model_dim 64, dim_mult 1-2-2-2).
name: Janner_UNet1d
params: {model_dim: 64, emb_dim: 64, dim_mult: [1, 2, 2, 2], kernel_size: 5, attention: false}
