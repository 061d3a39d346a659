"""What every part shares: configs and their checks, the console, MLflow tracking, the metric
registry, epoch budgets, a sweep's signals, the bivariate Gaussian."""
