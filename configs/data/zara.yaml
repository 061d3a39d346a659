name: zara
