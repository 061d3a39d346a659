"""ETH/UCY data: parsing, windows, splits and the LightningDataModule."""
