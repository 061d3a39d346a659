# The paper's loss: beta · |KDE CDF of squared Mahalanobis distances − χ²₂ CDF| + mean term.
name: cdf
regime: cdf
beta: ${model.beta}
bin_step: 0.01
temperature: 0.005
mean_term: l2      # l2 (the paper's equation) | mse (its abstract)
