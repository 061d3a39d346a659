name: zara1
