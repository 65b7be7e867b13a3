# SfBC's behaviour network: SfBC's MLP U-Net (down 512-256-128, Gaussian Fourier time features).
name: SfBC_UNet
params: {emb_dim: 64, hidden_dims: [512, 256, 128], time_embedding: fourier}
